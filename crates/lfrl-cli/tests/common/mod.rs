//! Running the `lfrl` binary as a user would, shared by the CLI test files.

// Each test file uses its own subset of these helpers.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// `lfrl args..` in `dir`.
pub fn lfrl(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lfrl")).args(args).current_dir(dir).output().expect("run lfrl")
}

/// Runs lfrl expecting success; returns the whole output.
pub fn ok_output(args: &[&str], dir: &Path) -> Output {
    let out = lfrl(args, dir);
    assert!(
        out.status.success(),
        "lfrl {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    out
}

/// Runs lfrl expecting success; returns stdout.
pub fn ok(args: &[&str], dir: &Path) -> String {
    String::from_utf8(ok_output(args, dir).stdout).expect("utf-8 stdout")
}

/// Runs lfrl expecting failure; returns stderr, which must be one line `error: ...` and exit 1.
pub fn fails(args: &[&str], dir: &Path) -> String {
    let out = lfrl(args, dir);
    assert!(!out.status.success(), "lfrl {args:?} should fail but succeeded");
    assert_eq!(out.status.code(), Some(1), "a refused input exits with 1, not a panic");
    let stderr = String::from_utf8(out.stderr).expect("utf-8 stderr");
    assert!(!stderr.contains("panicked"), "lfrl {args:?} panicked: {stderr}");
    assert!(
        stderr.starts_with("error: ") && stderr.trim_end().lines().count() == 1,
        "lfrl {args:?} should print one line `error: ...`, got:\n{stderr}"
    );
    stderr
}
