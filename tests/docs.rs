//! Every command of README.md and docs/*.md runs: each `$ lfrl ..` (or `$ cargo run --release --
//! ..`) line of a ```console block is run, with `--help` appended, by the binary under test.
//!
//! clap parses every argument before `--help` (an unknown flag, a bad value, an unknown
//! subcommand is an error) but skips the checks that need the whole line (required flags,
//! conflicts), so a documented command that no longer parses fails here without any training.
//! Commands that are not lfrl (cargo test, python, a shell loop) belong in ```sh or ```text
//! blocks; a console block that holds one is refused, so nothing there goes unchecked.

use std::path::{Path, PathBuf};

/// One documented command: where it is and the arguments after `lfrl`.
#[derive(Debug, PartialEq)]
struct DocCommand {
    line: usize,
    args: Vec<String>,
}

/// The `lfrl` commands of the ```console blocks of `markdown`, or the first line it cannot take
/// (`line N: why`).
fn console_commands(markdown: &str) -> Result<Vec<DocCommand>, String> {
    let mut commands = Vec::new();
    let mut fence: Option<&str> = None;
    for (index, text) in markdown.lines().enumerate() {
        let line = index + 1;
        let trimmed = text.trim_start();
        if let Some(info) = trimmed.strip_prefix("```") {
            fence = match fence {
                None => Some(info.trim()),
                Some(_) => None,
            };
            continue;
        }
        if fence != Some("console") {
            continue;
        }
        let Some(command) = trimmed.strip_prefix("$ ") else {
            continue; // the output a command printed
        };
        let args = command_args(command).map_err(|why| format!("line {line}: {why}: `{command}`"))?;
        commands.push(DocCommand { line, args });
    }
    if fence.is_some() {
        return Err("a ``` block is not closed".to_string());
    }
    Ok(commands)
}

/// The arguments after `lfrl` of one console command, without its `# comment` and anything from
/// an output redirection (`> file`) on.
fn command_args(command: &str) -> Result<Vec<String>, String> {
    let words = shell_words(command)?;
    let args = match words.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
        ["lfrl", ..] => &words[1..],
        ["cargo", "run", "--release", "--", ..] => &words[4..],
        _ => return Err("not an lfrl command (put other commands in a ```sh or ```text block)".to_string()),
    };
    if args.is_empty() {
        return Err("no subcommand".to_string());
    }
    Ok(args.to_vec())
}

/// Splits a command line as a POSIX shell would, minimally: words separated by blanks, '..' and
/// ".." quotes and backslash escapes, a `#` that starts a word begins a comment, `>` or `2>` (as a
/// word or a word's start) ends the arguments. Pipes, input redirections, command lists,
/// substitutions and `&` are refused: a documented command is one program's arguments.
fn shell_words(line: &str) -> Result<Vec<String>, String> {
    let mut words = Vec::new();
    let mut chars = line.chars().peekable();
    loop {
        while chars.next_if(|c| c.is_whitespace()).is_some() {}
        match chars.peek().copied() {
            None | Some('#' | '>') => break,
            Some('2') if line_has_redirection_at(&chars) => break,
            _ => {}
        }
        let mut word = String::new();
        while let Some(&c) = chars.peek() {
            if c.is_whitespace() {
                break;
            }
            chars.next();
            match c {
                '\'' => loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(q) => word.push(q),
                        None => return Err("unclosed ' quote".to_string()),
                    }
                },
                '"' => loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') if chars.peek().is_some_and(|n| matches!(n, '"' | '\\' | '$' | '`')) => {
                            word.push(chars.next().expect("peeked"))
                        }
                        Some('$' | '`') => return Err("substitution inside quotes".to_string()),
                        Some(q) => word.push(q),
                        None => return Err("unclosed \" quote".to_string()),
                    }
                },
                '\\' => word.push(chars.next().ok_or("a trailing backslash")?),
                '|' | '<' | ';' | '&' | '`' | '(' | ')' => return Err(format!("shell syntax `{c}`")),
                '$' => return Err("a shell variable or substitution".to_string()),
                '>' => return Err("a redirection inside a word".to_string()),
                _ => word.push(c),
            }
        }
        words.push(word);
    }
    Ok(words)
}

/// Whether the rest of the line starts with `2>`.
fn line_has_redirection_at(chars: &std::iter::Peekable<std::str::Chars>) -> bool {
    let mut ahead = chars.clone();
    ahead.next() == Some('2') && ahead.next() == Some('>')
}

/// Runs `lfrl ARGS.. --help` in `dir`; `Err` holds what it printed when it did not exit 0.
fn parses(args: &[String], dir: &Path) -> Result<(), String> {
    let out = crate::util::lfrl_command().args(args).arg("--help").current_dir(dir).output().expect("run lfrl");
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("exit {:?}: {}", out.status.code(), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// README.md and every docs/*.md, in name order.
fn documents() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ sits in the workspace root");
    let mut found: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .expect("read docs/")
        .map(|entry| entry.expect("docs/ entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "md"))
        .collect();
    found.sort();
    found.insert(0, root.join("README.md"));
    found
}

#[test]
fn every_documented_command_parses() {
    let dir = tempfile::tempdir().unwrap();
    let mut checked = 0;
    let mut failures = Vec::new();
    for path in documents() {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&path).unwrap();
        let commands = console_commands(&text).unwrap_or_else(|why| panic!("{name}: {why}"));
        for command in commands {
            checked += 1;
            if let Err(why) = parses(&command.args, dir.path()) {
                failures.push(format!("{name}:{}: lfrl {}: {why}", command.line, command.args.join(" ")));
            }
        }
    }
    assert!(failures.is_empty(), "documented commands that do not parse:\n{}", failures.join("\n"));
    // The README's quickstart alone has a dozen; far fewer means the extraction broke.
    assert!(checked >= 50, "only {checked} documented commands found");
    eprintln!("{checked} documented commands parse");
}

#[test]
fn the_readme_opens_with_the_two_commands() {
    let readme = std::fs::read_to_string(&documents()[0]).unwrap();
    let lines: Vec<&str> = readme.lines().collect();
    assert!(lines.len() <= 250, "README.md has {} lines, at most 250", lines.len());
    let first = |command: &str| lines.iter().position(|line| line.trim() == command);
    let main_job = first("cargo run --release -- lifelong --seeds 1 --out lifelong").expect("the main job");
    let tests = first("cargo test --workspace --release").expect("the test command");
    assert!(main_job < 40 && tests < 40, "the two commands are at the top (lines {main_job}, {tests})");
    let args: Vec<String> = ["lifelong", "--seeds", "1", "--out", "lifelong"].map(String::from).into();
    parses(&args, tempfile::tempdir().unwrap().path()).expect("the main job parses");
}

fn words(list: &[&str]) -> Vec<String> {
    list.iter().map(|word| word.to_string()).collect()
}

#[test]
fn a_wrong_flag_or_value_before_help_fails() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(parses(&words(&["train", "--env", "env1", "--steps", "3000"]), dir.path()), Ok(()));
    for wrong in [
        &["train", "--env", "env1", "--no-such-flag"][..],
        &["train", "--steps", "many"],
        &["fuse", "a.st", "--method", "entropyy"],
        &["cloud", "evolv", "--store", "s"],
        &["no-such-subcommand"],
    ] {
        let why = parses(&words(wrong), dir.path()).expect_err("a wrong command must fail");
        assert!(why.contains("error:"), "{wrong:?}: {why}");
    }
}

#[test]
fn console_blocks_give_their_lfrl_commands() {
    let markdown = "\
text
```console
$ lfrl train --env env2            # one model
saved env2.st
$ cargo run --release -- arenas --show env4 > my.toml
$ lfrl plot 'run a' \"run b\" --out x\\ y.png 2> err.txt
```
```sh
$ cargo test --workspace --release
for a in env1 env2; do lfrl arenas --render $a; done
```
```text
$ lfrl fuse a.st [--samples 50000]
```
";
    let commands = console_commands(markdown).unwrap();
    assert_eq!(
        commands,
        vec![
            DocCommand { line: 3, args: words(&["train", "--env", "env2"]) },
            DocCommand { line: 5, args: words(&["arenas", "--show", "env4"]) },
            DocCommand { line: 6, args: words(&["plot", "run a", "run b", "--out", "x y.png"]) },
        ]
    );
}

#[test]
fn console_blocks_refuse_what_cannot_be_checked() {
    for (line, why) in [
        ("$ cargo test --workspace --release", "not an lfrl command"),
        ("$ for s in 1 2; do lfrl train --seed $s; done", "shell syntax `;`"),
        ("$ examples/fleet.sh", "not an lfrl command"),
        ("$ lfrl train --env env1 | tee log", "shell syntax `|`"),
        ("$ lfrl train --env env1; lfrl eval a.st", "shell syntax `;`"),
        ("$ lfrl train --env $ENV", "a shell variable"),
        ("$ lfrl train --env 'env1", "unclosed ' quote"),
        ("$ lfrl # nothing", "no subcommand"),
    ] {
        let markdown = format!("```console\n{line}\n```\n");
        let error = console_commands(&markdown).expect_err(line);
        assert!(error.starts_with("line 2: ") && error.contains(why), "{line}: {error}");
    }
    assert!(console_commands("```console\n$ lfrl arenas\n").unwrap_err().contains("not closed"));
}

/// A heading's anchor as GitHub, GitLab and Gitea make it: lower case, spaces to hyphens, other
/// punctuation dropped.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The targets of the Markdown links and images `](target)` of `markdown`, outside code blocks.
fn link_targets(markdown: &str) -> Vec<String> {
    let mut targets = Vec::new();
    let mut in_code = false;
    for line in markdown.lines() {
        if line.trim_start().starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            continue;
        }
        let mut rest = line;
        while let Some(at) = rest.find("](") {
            rest = &rest[at + 2..];
            if let Some(end) = rest.find(')') {
                targets.push(rest[..end].to_string());
                rest = &rest[end..];
            }
        }
    }
    targets
}

#[test]
fn every_relative_link_resolves() {
    let mut broken = Vec::new();
    for path in documents() {
        let text = std::fs::read_to_string(&path).unwrap();
        let folder = path.parent().unwrap();
        for target in link_targets(&text) {
            if target.starts_with("http://") || target.starts_with("https://") {
                continue;
            }
            let (file, fragment) = target.split_once('#').unwrap_or((&target, ""));
            let linked = if file.is_empty() { path.clone() } else { folder.join(file) };
            if !linked.exists() {
                broken.push(format!("{}: {target}: no such file", path.display()));
                continue;
            }
            if fragment.is_empty() {
                continue;
            }
            let headings = std::fs::read_to_string(&linked).unwrap();
            let anchors: Vec<String> = headings
                .lines()
                .filter_map(|line| line.strip_prefix('#'))
                .map(|h| anchor(h.trim_start_matches('#')))
                .collect();
            if !anchors.iter().any(|a| a == fragment) {
                broken.push(format!("{}: {target}: no heading with that anchor", path.display()));
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn anchors_are_the_code_hosts() {
    assert_eq!(anchor(" The paper's experiments"), "the-papers-experiments");
    assert_eq!(anchor(" Retention: fusing on the states robots visit"), "retention-fusing-on-the-states-robots-visit");
    assert_eq!(anchor(" Fig. 6: the lifelong loop"), "fig-6-the-lifelong-loop");
    assert_eq!(link_targets("see [a](docs/a.md#b) and ![p](p.png)\n```\n[x](y)\n```\n"), ["docs/a.md#b", "p.png"]);
}
