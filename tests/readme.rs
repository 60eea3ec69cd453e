//! Every command in the `sh` blocks of README.md and of every `docs/*.md` runs as written: each
//! `vouch …` line is run from the repository's root (the built binary stands for `vouch`) and
//! must exit 0; the few that need hardware or take minutes are listed in [`NOT_RUN`] with the
//! reason, and are still parsed (`… --help` must exit 0: every flag exists and every value
//! parses). One [`NOT_RUN`] list serves all the files; an entry of it that matches no line of any
//! of them fails the test, so the list cannot go stale. Failures name the file and the line.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Commands not run here (matched as a substring of the joined command line), and why.
const NOT_RUN: &[(&str, &str)] = &[
    (
        "export PATH=",
        "puts `vouch` on the shell's path; the test runs the built binary itself",
    ),
    ("./scripts/test", "the test command itself (CI runs it)"),
    (
        "./scripts/run",
        "sets up the machine; CI runs it after the tests (.ci/run)",
    ),
    (
        "--link serial:",
        "needs a flight controller on a serial port",
    ),
    (
        "ardupilot-serial.toml",
        "needs the flight controller and a UVC camera",
    ),
    (
        "px4-serial.toml",
        "needs the flight controller and a UVC camera",
    ),
    ("--flights 420", "420 flights: about 5 minutes on 2 cores"),
    (
        "--flights 20",
        "20 flights per detector and lighting: minutes",
    ),
    (
        "characterize --copies 1000",
        "1000 rendered copies: about 280 s on 2 cores",
    ),
    (
        "--all-detectors",
        "every detector over the dataset: minutes",
    ),
    ("vouch tune", "a genetic search: minutes"),
    ("--duration-s 60", "a minute of real time"),
    (
        "--images photos/",
        "needs your own checkerboard photos (tests/calibrate.rs calibrates rendered ones)",
    ),
    (
        "--sequence DIR",
        "needs your own recorded sequence (tests/selfcal.rs calibrates a rendered one)",
    ),
    (
        "mkdir -p out/textures",
        "prepares the textures of the 40-flight run below it, which is not run",
    ),
    (
        "cp ../shared/data/",
        "prepares the textures of the 40-flight run below it, which is not run",
    ),
    (
        "--flights 12",
        "12 square flights over a real photo: about a minute of both cores",
    ),
    (
        "--flights 40",
        "40 flights over real photos: about 90 s of both cores",
    ),
    (
        "--flights 60",
        "60 pool flights: about 50 s of both cores each (the docs give the figures)",
    ),
    (
        "scripts/thermal-sets.py",
        "needs numpy and Pillow (target/test-peers); tests/eval_survey.rs makes its own 16-bit and low-contrast sets",
    ),
    (
        "--dataset out/strip16",
        "reads the set scripts/thermal-sets.py writes, which is not run",
    ),
    (
        "--dataset out/lowcontrast",
        "reads the set scripts/thermal-sets.py writes, which is not run",
    ),
    (
        "--dataset out/agc",
        "reads the set scripts/thermal-sets.py writes, which is not run",
    ),
    (
        "--test fuzz",
        "the fuzz test itself: ./scripts/test runs it (the longer run takes about 11 minutes)",
    ),
];

/// Commands whose exit status is not 0 by design (matched as in [`NOT_RUN`]), and why.
const EXIT: &[(&str, i32, &str)] = &[(
    "doctor --tlog ../shared/data/tlogs/ardusub_small.tlog",
    1,
    "the logged ArduSub is not set up for vouch: the doctor finds errors and says so",
)];

/// Longest a command may take before it counts as hung (not a speed check: the slowest run here
/// takes about 30 s of real time by design).
const HANG_S: u64 = 300;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The files whose `sh` blocks are run: README.md, then every `docs/*.md` in name order (as
/// paths relative to the repository's root, and their text).
fn sources(dir: &Path) -> Vec<(String, String)> {
    let mut names = vec!["README.md".to_string()];
    let mut docs: Vec<String> = std::fs::read_dir(dir.join("docs"))
        .expect("docs/")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".md"))
        .map(|n| format!("docs/{n}"))
        .collect();
    docs.sort();
    names.extend(docs);
    names
        .into_iter()
        .map(|n| {
            let text = std::fs::read_to_string(dir.join(&n)).unwrap_or_else(|e| panic!("{n}: {e}"));
            (n, text)
        })
        .collect()
}

/// The commands of a Markdown file's `sh` blocks: continuation lines joined, comments dropped.
fn commands(readme: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in readme.lines().enumerate() {
        let t = line.trim();
        if t.starts_with("```") {
            in_sh = !in_sh && t == "```sh";
            continue;
        }
        if !in_sh {
            continue;
        }
        let code = match t.find(" #") {
            Some(k) => t[..k].trim_end(),
            None => t,
        };
        if pending.is_none() && (code.is_empty() || code.starts_with('#')) {
            continue;
        }
        let (start, mut text) = pending.take().unwrap_or((i + 1, String::new()));
        match code.strip_suffix('\\') {
            Some(head) => {
                text.push_str(head.trim_end());
                text.push(' ');
                pending = Some((start, text));
            }
            None => {
                text.push_str(code);
                out.push((start, text));
            }
        }
    }
    out
}

/// Words as a POSIX shell splits them (quotes, no expansions: the README uses none).
fn words(cmd: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quote: Option<char> = None;
    let mut any = false;
    for c in cmd.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => cur.push(c),
            (None, '"' | '\'') => {
                quote = Some(c);
                any = true;
            }
            (None, c) if c.is_whitespace() => {
                if any || !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
                any = false;
            }
            (None, c) => cur.push(c),
        }
    }
    if any || !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Runs `vouch args…` in `dir`; (exit code, stderr tail) or a hang.
fn run(args: &[String], dir: &Path) -> Result<(Option<i32>, String), String> {
    let log = std::env::temp_dir().join(format!("vouch-readme-{}.log", std::process::id()));
    let err = std::fs::File::create(&log).map_err(|e| e.to_string())?;
    let mut child = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().map_err(|e| e.to_string())? {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(HANG_S) {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("still running after {HANG_S} s"));
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    let tail: Vec<&str> = text.lines().rev().take(12).collect();
    let tail: Vec<&str> = tail.into_iter().rev().collect();
    Ok((status.code(), tail.join("\n")))
}

#[test]
fn the_splitter_joins_lines_and_drops_comments() {
    let md = "text\n```sh\n# a comment\nvouch a --b 1 \\\n    --c \"x y\"   # why\n\nvouch d\n```\n```text\nvouch not-sh\n```\n";
    let c = commands(md);
    assert_eq!(c.len(), 2, "{c:?}");
    assert_eq!(c[0].0, 4);
    assert_eq!(words(&c[0].1), ["vouch", "a", "--b", "1", "--c", "x y"]);
    assert_eq!(c[1].1, "vouch d");
}

#[test]
fn the_sources_are_the_readme_and_every_doc() {
    let names: Vec<String> = sources(&root()).into_iter().map(|(n, _)| n).collect();
    assert_eq!(names[0], "README.md");
    assert!(
        names.iter().any(|n| n == "docs/calibration.md"),
        "{names:?}"
    );
    assert!(names[1..].windows(2).all(|w| w[0] < w[1]), "{names:?}");
}

#[test]
fn every_readme_and_docs_command_runs_as_written() {
    let dir = root();
    let mut cmds: Vec<(String, usize, String)> = Vec::new();
    for (name, text) in sources(&dir) {
        let found = commands(&text);
        if name == "README.md" {
            assert!(
                found.len() >= 10,
                "only {} commands found in README.md",
                found.len()
            );
        }
        cmds.extend(
            found
                .into_iter()
                .map(|(line, cmd)| (name.clone(), line, cmd)),
        );
    }
    let mut used = vec![false; NOT_RUN.len()];
    let mut failures = Vec::new();
    let mut ran = 0;
    for (file, line, cmd) in &cmds {
        let skip = NOT_RUN.iter().position(|(pat, _)| cmd.contains(pat));
        if let Some(k) = skip {
            used[k] = true;
        }
        let w = words(cmd);
        let is_vouch = w.first().map(String::as_str) == Some("vouch");
        if !is_vouch {
            if skip.is_none() {
                failures.push(format!(
                    "{file}:{line}: `{cmd}` is neither a vouch command nor listed in NOT_RUN"
                ));
            }
            continue;
        }
        let mut args: Vec<String> = w[1..].to_vec();
        if skip.is_some() {
            args.push("--help".into());
        }
        let t0 = Instant::now();
        eprintln!(
            "{file}:{line}: {cmd}{}",
            if skip.is_some() { " --help" } else { "" }
        );
        let want = match skip {
            Some(_) => 0,
            None => EXIT
                .iter()
                .find(|(pat, _, _)| cmd.contains(pat))
                .map_or(0, |e| e.1),
        };
        match run(&args, &dir) {
            Ok((Some(code), _)) if code == want => {
                if skip.is_none() {
                    ran += 1;
                }
                eprintln!("  ok, {:.1} s", t0.elapsed().as_secs_f64());
            }
            Ok((code, tail)) => failures.push(format!(
                "{file}:{line}: `{cmd}` exited {code:?}, not {want}:\n{tail}"
            )),
            Err(e) => failures.push(format!("{file}:{line}: `{cmd}`: {e}")),
        }
    }
    for (pat, _, why) in EXIT {
        if !cmds.iter().any(|(_, _, c)| c.contains(pat)) {
            failures.push(format!(
                "EXIT entry {pat:?} ({why}) matches no command of README.md or docs/*.md: remove it"
            ));
        }
    }
    for ((pat, why), u) in NOT_RUN.iter().zip(&used) {
        if !u {
            failures.push(format!(
                "NOT_RUN entry {pat:?} ({why}) matches no command of README.md or docs/*.md: remove it"
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    assert!(ran >= 8, "only {ran} commands were run");
}
