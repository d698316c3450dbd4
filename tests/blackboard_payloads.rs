//! Frames and features go from a writer process to a reader without copies: the reader's view of the current
//! sample lies in a shared-memory mapping, and it is the writer's accepted sample.

use std::time::Duration;

use blackboard::Space;
use harness::TestDomain;
use shared::{Features, Frame};

/// Whether `addr` lies in a mapping of a file under /dev/shm in this process.
fn in_shared_memory(addr: usize) -> bool {
    let maps = std::fs::read_to_string("/proc/self/maps").unwrap_or_default();
    maps.lines().any(|l| {
        let mut parts = l.split_whitespace();
        let range = parts.next().unwrap_or("");
        let path = l.split_whitespace().nth(5).unwrap_or("");
        let (a, b) = range.split_once('-').unwrap_or(("0", "0"));
        let a = usize::from_str_radix(a, 16).unwrap_or(0);
        let b = usize::from_str_radix(b, 16).unwrap_or(0);
        path.starts_with("/dev/shm/") && (a..b).contains(&addr)
    })
}

#[test]
fn a_reader_gets_the_writers_frame_sample_itself() {
    let td = TestDomain::new("frames");
    let mut daemon = td.start_daemon();
    {
        let space = Space::builder("frame-reader")
            .domain(td.domain().clone())
            .wait_for_daemon(Some(Duration::from_secs(5)))
            .open()
            .unwrap();
        let mut frames = space.payload_reader::<Frame>("camera").unwrap();
        let mut features = space.payload_reader::<Features>("features").unwrap();
        let trig = frames.trigger().unwrap();
        let mut writer = td.spawn_piped(
            "bbprobe",
            &[
                "bench-write",
                "--kind",
                "frame",
                "--key",
                "camera",
                "--count",
                "300",
                "--pause-us",
                "5000",
                "--fill",
            ],
        );
        let mut fwriter = td.spawn_piped(
            "bbprobe",
            &[
                "bench-write",
                "--kind",
                "features",
                "--key",
                "features",
                "--count",
                "300",
                "--pause-us",
                "5000",
            ],
        );
        let mut checked = 0;
        while checked < 50 {
            assert!(
                trig.wait(Duration::from_secs(5)).unwrap() > 0,
                "no frame within 5 s"
            );
            let Some(v) = frames.latest().unwrap() else {
                continue;
            };
            let h = *v.header();
            assert_eq!((h.width, h.height), (640, 480));
            assert_eq!(v.data().len(), 640 * 480 * 3);
            // The writer fills frame i with the byte i.
            assert!(v
                .data()
                .iter()
                .step_by(4099)
                .all(|&b| b == h.frame_seq as u8));
            assert!(
                in_shared_memory(v.data().as_ptr() as usize),
                "the frame must be read in place"
            );
            assert_eq!(
                v.entry().payload_seq,
                h.tag.seq,
                "the table names this sample as current"
            );
            checked += 1;
        }
        let f = features
            .latest()
            .unwrap()
            .expect("features are valid while written");
        assert_eq!(f.header().dim, 384);
        assert_eq!(f.data().len(), 384);
        assert!(in_shared_memory(f.data().as_ptr() as usize));
        // A payload key cannot be read as another kind.
        assert!(space.payload_reader::<Features>("camera").is_err());
        writer.kill_hard();
        fwriter.kill_hard();
        // The writer is gone: the entry expires (validity 1 s) and the reader says so instead of failing.
        std::thread::sleep(Duration::from_millis(1200));
        assert!(frames.latest().unwrap().is_none());
    }
    assert_eq!(daemon.terminate(Duration::from_secs(5)), Some(0));
}

/// `bbprobe wake-floor` (the benchmark's reference) really crosses two processes and reports every wake-up.
#[test]
fn wake_floor_reports_every_wake_up_of_its_child() {
    let out = std::process::Command::new(harness::bin("bbprobe"))
        .args(["wake-floor", "--count", "200", "--pause-us", "200"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["n"], 200, "{report}");
    let p50 = report["p50_us"].as_f64().unwrap();
    assert!(
        p50 > 0.0 && p50 <= report["max_us"].as_f64().unwrap(),
        "{report}"
    );
}
