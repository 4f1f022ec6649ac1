//! Running the `lfrl` binary as a user would.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The `lfrl` binary of this workspace, built once per test run with the test's own profile.
///
/// The tests live in a package of their own, and cargo builds a package's binaries only for its
/// own integration tests, so the first call runs `cargo build -p lfrl-cli` (cargo has released
/// its build lock by the time tests run) and every call returns `target/<profile>/lfrl`.
pub fn lfrl_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let exe = std::env::current_exe().expect("path of the test binary");
        // target/<profile>/deps/cli-<hash> -> target/<profile>
        let profile_dir = exe.parent().and_then(Path::parent).expect("test binary under target/<profile>/deps");
        let mut cargo = Command::new(env!("CARGO"));
        cargo.args(["build", "--quiet", "--package", "lfrl-cli", "--bin", "lfrl"]);
        if cfg!(feature = "candle") {
            cargo.args(["--features", "candle"]);
        }
        if profile_dir.file_name().is_some_and(|name| name == "release") {
            cargo.arg("--release");
        }
        let status = cargo.current_dir(env!("CARGO_MANIFEST_DIR")).status().expect("run cargo build");
        assert!(status.success(), "cargo build -p lfrl-cli failed");
        let bin = profile_dir.join(format!("lfrl{}", std::env::consts::EXE_SUFFIX));
        assert!(bin.is_file(), "cargo build -p lfrl-cli did not write {}", bin.display());
        bin
    })
}

/// A command running the `lfrl` binary. Admission by simulation is off
/// (`LFRL_ADMIT_EPISODES=0`): the tests' models are trained for a few hundred steps or are
/// random, and admission refuses what cannot reach its goals; tests of admission give
/// `--admit-episodes`, which wins over the variable.
pub fn lfrl_command() -> Command {
    let mut command = Command::new(lfrl_bin());
    command.env("LFRL_ADMIT_EPISODES", "0");
    command
}

/// `lfrl args..` in `dir`.
pub fn lfrl(args: &[&str], dir: &Path) -> Output {
    lfrl_command().args(args).current_dir(dir).output().expect("run lfrl")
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

/// `lfrl args..` in `dir`, started and left running, its output piped, and its process id for
/// [`interrupt`].
#[cfg(unix)]
pub fn spawn(args: &[&str], dir: &Path) -> (std::process::Child, String) {
    let child = lfrl_command()
        .args(args)
        .current_dir(dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start lfrl");
    let pid = child.id().to_string();
    (child, pid)
}

/// A real SIGINT to process `pid`.
#[cfg(unix)]
pub fn interrupt(pid: &str) {
    assert!(Command::new("kill").args(["-INT", pid]).status().unwrap().success());
}

/// Polls `done` every 20 ms until it holds; fails naming `what` after `seconds`.
#[cfg(unix)]
pub fn wait_until(seconds: u64, what: &str, mut done: impl FnMut() -> bool) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(seconds);
    while !done() {
        assert!(std::time::Instant::now() < deadline, "{what}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Saves a model of random weights from `seed` as `dir/name`: `n_inputs` -> 64 -> 64 -> 5, of the
/// default simulator's spec cut to `n_inputs` inputs, of no recorded lineage.
pub fn write_random_model(dir: &Path, name: &str, n_inputs: usize, seed: u64) -> PathBuf {
    let path = dir.join(name);
    lfrl_rl::ModelFile::builder().n_inputs(n_inputs).init_seed(seed).build().save(&path).unwrap();
    path
}
