//! Running the `bedside` binary as a user would, for the command-line tests.

use std::io::Write;
use std::process::{Command, Output};

/// Runs `bedside` with `args` and extra environment variables (RUST_LOG removed, so the output is
/// only what the user sees).
pub fn bedside_with_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_bedside"));
    cmd.args(args).env_remove("RUST_LOG");
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().expect("bedside runs")
}

pub fn bedside(args: &[&str]) -> Output {
    bedside_with_env(args, &[])
}

/// Stdout and stderr together.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A temporary `.toml` profile with `toml` in it.
pub fn profile(toml: &str) -> tempfile::NamedTempFile {
    let mut f = tempfile::Builder::new()
        .suffix(".toml")
        .tempfile()
        .expect("temp file");
    f.write_all(toml.as_bytes()).expect("write profile");
    f
}

/// `bedside config check` on a temporary profile holding `toml`.
pub fn check_profile(toml: &str) -> Output {
    let file = profile(toml);
    let path = file.path().to_str().expect("temp path is UTF-8");
    bedside(&["config", "check", path])
}

/// Checks `toml` and requires exit 2 with every one of `keys` named in the output.
pub fn assert_refused_naming(toml: &str, keys: &[&str]) {
    let out = check_profile(toml);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(2), "{all}");
    for key in keys {
        assert!(all.contains(key), "{key} not named in: {all}");
    }
}
