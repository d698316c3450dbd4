//! Where the benchmarks run: the repository, its release binaries, the clock and the load, and the children a
//! benchmark builds and starts.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;

/// The repository root: the nearest folder at or above the current one holding `scripts/bench` and `Cargo.toml`,
/// else the one two levels above the folder of this executable (`target/release/bench`).
pub fn root() -> anyhow::Result<PathBuf> {
    let is_root = |d: &Path| d.join("scripts/bench").is_file() && d.join("Cargo.toml").is_file();
    let cwd = std::env::current_dir().context("cannot read the current folder")?;
    if let Some(d) = cwd.ancestors().find(|d| is_root(d)) {
        return Ok(d.to_path_buf());
    }
    let exe = std::env::current_exe().context("cannot find this executable")?;
    exe.ancestors()
        .find(|d| is_root(d))
        .map(Path::to_path_buf)
        .context(
            "not inside the whatisthis repository: run bench from the checkout (scripts/bench)",
        )
}

/// `${CARGO_TARGET_DIR:-ROOT/target}/release`, where `cargo build --release` puts the binaries.
pub fn release_dir(root: &Path) -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map_or_else(|| root.join("target"), PathBuf::from)
        .join("release")
}

/// `cargo build --release -q ARGS` in the repository.
pub fn build_release(root: &Path, args: &[&str]) -> anyhow::Result<()> {
    eprintln!("[bench] building (release)…");
    let status = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
        .current_dir(root)
        .args(["build", "--release", "-q"])
        .args(args)
        .status()
        .context("cannot run cargo")?;
    anyhow::ensure!(
        status.success(),
        "cargo build --release {} failed",
        args.join(" ")
    );
    Ok(())
}

/// Fails, naming the build to run, unless every binary is in `dir`: the harness starts them from there.
pub fn need_binaries(dir: &Path, names: &[&str]) -> anyhow::Result<()> {
    for name in names {
        anyhow::ensure!(
            dir.join(name).is_file(),
            "{} is missing: build it with `cargo build --release --bin {name}`",
            dir.join(name).display()
        );
    }
    Ok(())
}

/// The 1, 5 and 15 minute load averages, e.g. "0.44 1.20 2.06".
pub fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

/// The command line a run is recorded under: `scripts/bench NAME ARGS`, each argument quoted where the shell
/// would need it.
pub fn command_line(benchmark: &str, args: &[String]) -> String {
    let mut line = format!("scripts/bench {benchmark}");
    for a in args {
        line.push(' ');
        line.push_str(&shell_word(a));
    }
    line
}

fn shell_word(a: &str) -> String {
    let plain = !a.is_empty()
        && a.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.,/=:+@%".contains(c));
    if plain {
        a.to_owned()
    } else {
        format!("'{}'", a.replace('\'', r"'\''"))
    }
}

/// Now in UTC, as the history writes it: "2026-12-17 05:10 UTC".
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    utc_minute(secs)
}

/// Seconds since 1970 as "YYYY-MM-DD HH:MM UTC".
fn utc_minute(secs: u64) -> String {
    let (days, rest) = (secs / 86_400, secs % 86_400);
    let (year, month, day) = civil_date(days as i64);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02} UTC",
        rest / 3600,
        rest % 3600 / 60
    )
}

/// The Gregorian date `days` after 1970-01-01, counted in 400-year eras of 146,097 days from 0000-03-01 so that
/// the leap day ends a year.
fn civil_date(days: i64) -> (i64, u32, u32) {
    let shifted = days + 719_468;
    let era = shifted.div_euclid(146_097);
    let day_of_era = shifted.rem_euclid(146_097);
    let year_of_era =
        (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let month_from_march = (5 * day_of_year + 2) / 153;
    let day = (day_of_year - (153 * month_from_march + 2) / 5 + 1) as u32;
    let month = if month_from_march < 10 {
        month_from_march + 3
    } else {
        month_from_march - 9
    } as u32;
    let year = year_of_era + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// A folder under the system's temporary folder, removed when dropped.
pub struct TempDir {
    /// Where it is.
    pub path: std::path::PathBuf,
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// A new, owner-only temporary folder whose name starts with `tag`.
pub fn tempdir(tag: &str) -> anyhow::Result<TempDir> {
    use std::os::unix::fs::DirBuilderExt;
    let base = std::env::temp_dir();
    for n in 0..1000u32 {
        let path = base.join(format!("{tag}-{}-{n}", std::process::id()));
        match std::fs::DirBuilder::new().mode(0o700).create(&path) {
            Ok(()) => return Ok(TempDir { path }),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot create {}", path.display())),
        }
    }
    anyhow::bail!("cannot create a temporary folder in {}", base.display())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_across_leap_days_and_year_ends() {
        for (secs, date) in [
            (0, "1970-01-01 00:00 UTC"),
            (951_782_400, "2000-02-29 00:00 UTC"),
            (1_709_251_199, "2024-02-29 23:59 UTC"),
            (1_735_689_600, "2025-01-01 00:00 UTC"),
        ] {
            assert_eq!(utc_minute(secs), date, "{secs} s since 1970");
        }
    }

    #[test]
    fn command_lines_quote_what_the_shell_would_split() {
        let args = [
            "--models".to_owned(),
            "dinov2-s14 efficientnet-lite0".to_owned(),
        ];
        assert_eq!(
            command_line("perception", &args),
            "scripts/bench perception --models 'dinov2-s14 efficientnet-lite0'"
        );
    }
}
