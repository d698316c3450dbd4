//! Issue 18, row 4 (the blackboard's files): another local user must not be able to read the table, overwrite a
//! file through a planted link, or stall the domain's processes with files made under our names. The parts that
//! need a second user are played by root giving a file to `nobody` (uid 65534); run as another user, those
//! parts are skipped (said on stderr).

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use harness::TestDomain;

const STOP: Duration = Duration::from_secs(5);
const NOBODY: u32 = 65534;

fn mode(path: &Path) -> u32 {
    std::fs::symlink_metadata(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .mode()
        & 0o777
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

fn give_to_nobody(path: &Path) {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: lchown on a path we made; a NUL-terminated string.
    let rc = unsafe { libc::lchown(c.as_ptr(), NOBODY, NOBODY) };
    assert_eq!(rc, 0, "lchown {}", path.display());
}

/// Runs `bin args…` for at most `limit`; its exit code (None if it had to be killed: a hang) and its stderr.
fn run_bounded(
    td: &TestDomain,
    bin: &str,
    args: &[&str],
    limit: Duration,
) -> (Option<i32>, String) {
    let log = log_path(td, bin);
    let mut p = td.spawn_logged(bin, args, &log);
    let code = p.wait_for(limit);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    (code, text)
}

fn log_path(td: &TestDomain, what: &str) -> PathBuf {
    std::env::temp_dir().join(format!("{}-{what}-{}.log", td.name(), rand_suffix()))
}

fn rand_suffix() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos())
}

fn wait_until(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < limit, "{what} within {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn the_domains_files_are_owner_only_and_a_planted_link_is_not_followed() {
    let td = TestDomain::new("private");
    // Made beforehand with the usual 0755, as a script or another tool might.
    std::fs::create_dir_all(td.domain().root()).unwrap();
    std::fs::set_permissions(td.domain().root(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let victim_dir = std::env::temp_dir().join(format!("{}-victim", td.name()));
    std::fs::create_dir_all(&victim_dir).unwrap();
    let victim = victim_dir.join("precious");
    std::fs::write(&victim, "precious").unwrap();
    let tmp = td.domain().root().join("table.tmp");
    std::os::unix::fs::symlink(&victim, &tmp).unwrap();

    let mut daemon = td.start_daemon();
    let root = td.domain().root();
    let user_root = root.parent().unwrap().to_owned();
    assert_eq!(mode(&user_root), 0o700, "{}", user_root.display());
    assert_eq!(mode(&root), 0o700, "{}", root.display());

    td.bb(&["put", "secret", "1"]).ok();
    let snapshot = root.join("table.snapshot");
    wait_until("the snapshot", Duration::from_secs(2), || {
        std::fs::read_to_string(&snapshot).is_ok_and(|t| t.contains("secret"))
    });
    assert_eq!(mode(&snapshot), 0o600);
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
    assert!(
        std::fs::symlink_metadata(&tmp).is_err(),
        "the planted link is gone"
    );

    // Shared memory of the domain: nobody else may write it (iceoryx2 makes its node counter 0666).
    wait_until(
        "shared memory made owner-only",
        Duration::from_secs(2),
        || {
            td.shm_files()
                .iter()
                .all(|f| mode(&Path::new("/dev/shm").join(f)) & 0o022 == 0)
        },
    );
    let prefix = td.domain().prefix();
    assert!(
        prefix.contains(&format!("_{}_", unsafe { libc::geteuid() })),
        "the user id is part of the prefix: {prefix}"
    );
    assert_eq!(daemon.terminate(STOP), Some(0));
    std::fs::remove_dir_all(&victim_dir).unwrap();
}

#[test]
fn files_of_another_user_are_refused_with_a_clear_error_never_a_hang() {
    if !is_root() {
        eprintln!("skipped: needs root to play another user");
        return;
    }
    let td = TestDomain::new("foreign");
    let limit = Duration::from_secs(8);

    // A file planted in /dev/shm under the domain's prefix, as another user could.
    let planted = PathBuf::from("/dev/shm").join(format!("{}planted", td.domain().prefix()));
    std::fs::write(&planted, b"").unwrap();
    give_to_nobody(&planted);
    let (code, err) = run_bounded(&td, "bb", &["--wait", "1", "list"], limit);
    assert_eq!(code, Some(1), "bb must end with an error: {err}");
    assert!(
        err.contains(&planted.display().to_string()) && err.contains("belongs to user 65534"),
        "{err}"
    );
    let (code, err) = run_bounded(&td, "blackboardd", &[], limit);
    assert_eq!(code, Some(1), "the daemon must refuse to start: {err}");
    assert!(err.contains("belongs to user 65534"), "{err}");
    std::fs::remove_file(&planted).unwrap();

    // The domain's directory made by another user.
    std::fs::create_dir_all(td.domain().root()).unwrap();
    give_to_nobody(&td.domain().root());
    let (code, err) = run_bounded(&td, "blackboardd", &[], limit);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains(&td.domain().root().display().to_string()) && err.contains("65534"),
        "{err}"
    );
    std::fs::remove_dir_all(td.domain().root()).unwrap();

    // A truncated node-counter file: clients end after a bounded wait with an error naming it.
    let mut daemon = td.start_daemon();
    let counter = td
        .shm_files()
        .into_iter()
        .find(|f| f.ends_with(".global_mgmt"))
        .expect("iceoryx2's node counter");
    let counter = Path::new("/dev/shm").join(counter);
    std::fs::OpenOptions::new()
        .write(true)
        .open(&counter)
        .unwrap()
        .set_len(0)
        .unwrap();
    let (code, err) = run_bounded(&td, "bb", &["--wait", "1", "list"], limit);
    assert_eq!(code, Some(1), "bb must not hang: {err}");
    assert!(
        err.contains(&counter.display().to_string()) && err.contains("empty"),
        "{err}"
    );
    assert_eq!(daemon.terminate(STOP), Some(0));
}
