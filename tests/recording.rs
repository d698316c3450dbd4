//! `bb record`, `bb play` and `bb info` with the real daemon: a recording played into a fresh domain and
//! recorded there again holds the same entries (keys, values, order, priorities, validities); a recorder held
//! off the CPU still records every accepted write (and no refused one), and counts, key by key, what outlasted
//! its queues; bad recordings, a key of the wrong type and a full disk are clear errors, and what was recorded
//! before the disk filled stays readable.

use std::path::Path;
use std::time::Duration;

use blackboard::WriteOptions;
use harness::{wait_for_log, Proc, TestDomain};
use shared::payload::{Audio, AudioHeader, FeatureHeader, Features};

fn path(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// Starts `bb record ARGS` and waits until it listens.
fn start_recorder(td: &TestDomain, args: &[&str], log: &Path) -> Proc {
    let mut all = vec!["record"];
    all.extend_from_slice(args);
    let p = td.spawn_logged("bb", &all, log);
    assert!(
        wait_for_log(log, "recording ", Duration::from_secs(20)),
        "the recorder did not start:\n{}",
        std::fs::read_to_string(log).unwrap_or_default()
    );
    p
}

/// Stops a recorder with SIGINT; its JSON summary.
fn stop_recorder(mut p: Proc, log: &Path) -> serde_json::Value {
    p.signal(libc::SIGINT);
    let (code, out) = p.finish(Duration::from_secs(20));
    let log = std::fs::read_to_string(log).unwrap_or_default();
    assert_eq!(code, Some(0), "the recorder failed:\n{out}\n{log}");
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("no summary ({e}):\n{out}\n{log}"))
}

/// `bb info --entries` in the order the daemon accepted them (the order of the file, which a sort by time
/// keeps), without what a replay changes (the writer, sequence numbers, times).
fn entries(td: &TestDomain, file: &Path) -> Vec<serde_json::Value> {
    let out = td.bb(&["info", "--entries", path(file)]).ok();
    let mut all: Vec<serde_json::Value> = out
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    all.sort_by_key(|v| v["written_ns"].as_u64());
    for v in &mut all {
        let o = v.as_object_mut().expect("an object");
        for k in ["writer", "seq", "written_ns"] {
            o.remove(k);
        }
    }
    all
}

/// Writes one of every kind into the domain: frames from a real camera, features and audio from a client,
/// small values and an invalidation from `bb`.
fn write_a_session(td: &TestDomain) {
    let mut camera = td.spawn_piped(
        "camera",
        &[
            "--source",
            "synthetic",
            "--size",
            "160x120",
            "--fps",
            "20",
            "--frames",
            "20",
        ],
    );
    let space = td.client("session");
    let mut features = space
        .payload_writer::<Features>("features")
        .expect("features writer");
    let mut audio = space
        .payload_writer::<Audio>("audio")
        .expect("audio writer");
    for i in 0..5u64 {
        let values: Vec<f32> = (0..384).map(|j| (i * 1000 + j) as f32 / 7.0).collect();
        let header = FeatureHeader::new(384, i + 1, shared::clock::now_ns(), "test-model");
        // The last one has expired before any reader can wake: it was accepted all the same, so it is recorded.
        let options = WriteOptions {
            validity: Some(if i == 4 { 1e-6 } else { 0.5 }),
            priority: 1.0,
        };
        assert!(features
            .write_slice(header, &values, options)
            .unwrap()
            .accepted());
        std::thread::sleep(Duration::from_millis(50));
    }
    let samples: Vec<i16> = (0..8000).map(|i| ((i * 37) % 2000) as i16 - 1000).collect();
    let now = shared::clock::now_ns();
    let header = AudioHeader::new(16_000, now - 500_000_000, now).with_candidate(2);
    let options = WriteOptions {
        validity: Some(2.0),
        priority: 1.0,
    };
    assert!(audio
        .write_slice(header, &samples, options)
        .unwrap()
        .accepted());
    td.bb(&["put", "text", "this is a cup", "--validity", "1"])
        .ok();
    td.bb(&["put", "speaking", "true", "--priority", "2"]).ok();
    td.bb(&[
        "put",
        "face",
        "mouth=open,expression=happy",
        "--validity",
        "1",
    ])
    .ok();
    td.bb(&["put", "probe/count", "41"]).ok();
    td.bb(&["put", "probe/level", "0.125", "--priority", "0.5"])
        .ok();
    td.bb(&["invalidate", "speaking", "--priority", "2"]).ok();
    assert_eq!(
        camera.wait_for(Duration::from_secs(30)),
        Some(0),
        "the camera failed"
    );
}

#[test]
fn a_recording_played_into_a_fresh_domain_records_the_same_entries() {
    let work = tempfile::tempdir().expect("temp dir");
    let first = work.path().join("first.mcap");
    let second = work.path().join("second.mcap");

    let td = TestDomain::new("rec1");
    let mut daemon = td.start_daemon();
    let log = work.path().join("record1.log");
    let recorder = start_recorder(&td, &["-o", path(&first), "--json"], &log);
    write_a_session(&td);
    std::thread::sleep(Duration::from_millis(300));
    let summary = stop_recorder(recorder, &log);
    assert_eq!(summary["missed"], 0, "{summary}");
    assert_eq!(summary["keys"]["camera"]["entries"], 20, "{summary}");

    let info = td.bb(&["info", "--json", path(&first)]).ok();
    let info: serde_json::Value = serde_json::from_str(info.stdout.trim()).expect("info JSON");
    assert_eq!(info["complete"], true, "{info}");
    assert_eq!(info["keys"]["camera"]["kinds"][0], "frame", "{info}");
    assert_eq!(info["keys"]["speaking"]["invalidations"], 1, "{info}");
    let table = td.bb(&["info", path(&first)]).ok();
    assert!(table.stdout.contains("features"), "{}", table.stdout);
    check_as_foxglove_would(&first, summary["entries"].as_u64().expect("entries"));

    // Played every key into a fresh domain and recorded there.
    let replay = td.extended("b");
    let mut daemon2 = replay.start_daemon();
    let log2 = work.path().join("record2.log");
    let recorder = start_recorder(&replay, &["-o", path(&second), "--json"], &log2);
    let played = replay.bb(&["play", path(&first)]).ok();
    assert!(played.stdout.contains("0 refused"), "{}", played.stdout);
    std::thread::sleep(Duration::from_millis(300));
    let summary2 = stop_recorder(recorder, &log2);
    assert_eq!(summary2["missed"], 0, "{summary2}");

    let (a, b) = (entries(&td, &first), entries(&td, &second));
    assert_eq!(a.len(), summary["entries"].as_u64().unwrap() as usize);
    assert_eq!(
        a, b,
        "the replay's recording differs from the recording played"
    );

    for (td, d) in [(&td, &mut daemon), (&replay, &mut daemon2)] {
        assert_eq!(d.terminate(Duration::from_secs(10)), Some(0));
        td.assert_nothing_left();
    }
}

/// `bb info --entries` of one key, in file order.
fn entries_of(td: &TestDomain, file: &Path, key: &str) -> Vec<serde_json::Value> {
    let out = td.bb(&["info", "--entries", path(file)]).ok();
    out.stdout
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("a JSON line"))
        .filter(|v| v["key"] == key)
        .collect()
}

#[test]
fn a_recorder_held_off_the_cpu_records_every_accepted_write_and_counts_what_its_queues_lost() {
    let work = tempfile::tempdir().expect("temp dir");
    let td = TestDomain::new("reclate");
    let mut daemon = td.start_daemon();
    let a = td.client("a");
    let b = td.client("b");
    let mut features_a = a.payload_writer::<Features>("features").expect("writer a");
    let mut features_b = b.payload_writer::<Features>("features").expect("writer b");
    let values = vec![0.25f32; 384];
    let feature = |writer: &mut blackboard::PayloadWriter<'_, Features>, n: u64, priority: f64| {
        let header = FeatureHeader::new(384, n, shared::clock::now_ns(), "test-model");
        let options = WriteOptions {
            validity: Some(30.0),
            priority,
        };
        writer
            .write_slice(header, &values, options)
            .unwrap()
            .accepted()
    };
    let count = |from: i64, to: i64| {
        for i in from..to {
            assert!(a.write("probe/count", i).unwrap().accepted());
        }
    };

    // Held off the CPU (SIGSTOP) for far longer than a frame's period while 300 small values are written, and 3
    // feature vectors (the channel's queue holds 4) with a refused one among them, published all the same.
    let file = work.path().join("late.mcap");
    let log = work.path().join("late.log");
    let recorder = start_recorder(&td, &["-o", path(&file), "--json"], &log);
    recorder.signal(libc::SIGSTOP);
    count(0, 300);
    assert!(feature(&mut features_a, 1, 1.0));
    assert!(
        !feature(&mut features_b, 2, 0.5),
        "b's write should be refused"
    );
    assert!(feature(&mut features_a, 3, 1.0));
    assert!(feature(&mut features_a, 4, 1.0));
    std::thread::sleep(Duration::from_millis(200));
    recorder.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    let summary = stop_recorder(recorder, &log);
    assert_eq!(summary["missed"], 0, "{summary}");
    assert_eq!(summary["keys"]["probe/count"]["entries"], 300, "{summary}");
    assert_eq!(summary["keys"]["features"]["entries"], 3, "{summary}");
    let counts: Vec<String> = entries_of(&td, &file, "probe/count")
        .iter()
        .map(|v| v["value"].as_str().expect("a value").to_owned())
        .collect();
    let expected: Vec<String> = (0..300).map(|i| i.to_string()).collect();
    assert_eq!(counts, expected, "every write, in the order accepted");
    for v in entries_of(&td, &file, "features") {
        assert_eq!(
            (&v["writer"], &v["priority"]),
            (&"a".into(), &1.0.into()),
            "{v}"
        );
    }

    // Late by more than the queues hold: 1,100 small values (the journal holds 1,024), then 6 feature vectors
    // (the channel's queue holds 4). What is lost is counted, key by key, and the recording says so.
    let file = work.path().join("later.mcap");
    let log = work.path().join("later.log");
    let mut recorder = start_recorder(&td, &["-o", path(&file), "--json"], &log);
    recorder.signal(libc::SIGSTOP);
    count(300, 1400);
    for n in 5..11 {
        assert!(feature(&mut features_a, n, 1.0));
    }
    recorder.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    recorder.signal(libc::SIGINT);
    let (code, out) = recorder.finish(Duration::from_secs(20));
    let log = std::fs::read_to_string(&log).unwrap_or_default();
    assert_eq!(
        code,
        Some(4),
        "a recording that missed writes exits 4:\n{out}\n{log}"
    );
    let summary: serde_json::Value = serde_json::from_str(out.trim()).expect("a summary");
    for (key, written) in [("probe/count", 1100), ("features", 6)] {
        let k = &summary["keys"][key];
        let (recorded, missed) = (
            k["entries"].as_u64().unwrap(),
            k["missed"].as_u64().unwrap(),
        );
        assert_eq!(recorded + missed, written, "{key}: {summary}");
        assert!(missed > 0, "{key}: {summary}");
        assert_eq!(entries_of(&td, &file, key).len() as u64, recorded, "{key}");
    }
    assert!(log.contains("left the daemon's journal"), "{log}");
    assert!(log.contains("left the channel's queue"), "{log}");

    drop((features_a, features_b));
    drop((a, b));
    assert_eq!(daemon.terminate(Duration::from_secs(10)), Some(0));
    td.assert_nothing_left();
}

#[test]
fn bad_recordings_wrong_keys_and_a_full_disk_are_clear_errors() {
    let work = tempfile::tempdir().expect("temp dir");
    let td = TestDomain::new("recbad");
    let mut daemon = td.start_daemon();

    // Not MCAP at all.
    let foreign = work.path().join("foreign.mcap");
    std::fs::write(&foreign, "name,value\ncup,1\n").unwrap();
    for cmd in [&["info"][..], &["play"][..]] {
        let out = td.bb(&[cmd, &[path(&foreign)]].concat()).no_panic();
        assert_eq!(out.code, Some(1), "{out:?}");
        assert!(out.stderr.contains("not an MCAP file"), "{out:?}");
    }

    // A full disk: the file may grow to 2.5 MB (RLIMIT_FSIZE; the signal it sends ignored, as a full disk
    // sends none), and raw frames of 0.9 MB come at 30 a second.
    let full = work.path().join("full.mcap");
    let mut camera = td.spawn_piped("camera", &["--source", "synthetic", "--fps", "30"]);
    let script = format!(
        "ulimit -f 2500; trap '' XFSZ; exec {} record camera --compression none -o {}",
        harness::bin("bb").display(),
        path(&full)
    );
    let out = std::process::Command::new("bash")
        .args(["-c", &script])
        .env("WHATISTHIS_DOMAIN", td.name())
        .output()
        .expect("bash");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains("recording stopped after") && stderr.contains("is readable"),
        "{stderr}"
    );
    camera.terminate(Duration::from_secs(10));
    let info = td.bb(&["info", "--json", path(&full)]).ok();
    let info: serde_json::Value = serde_json::from_str(info.stdout.trim()).expect("info JSON");
    assert_eq!(info["complete"], false, "{info}");
    assert!(
        info["keys"]["camera"]["entries"].as_u64() >= Some(1),
        "{info}"
    );
    let table = td.bb(&["info", path(&full)]).ok();
    assert!(table.stdout.contains("INCOMPLETE"), "{}", table.stdout);

    // A file cut before its first message.
    let cut = work.path().join("cut.mcap");
    std::fs::write(&cut, &std::fs::read(&full).unwrap()[..20]).unwrap();
    let out = td.bb(&["info", path(&cut)]).no_panic();
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(out.stderr.contains("before its first message"), "{out:?}");

    // A declared key holding a type the domain does not declare for it, and an MCAP file of another tool: nothing
    // is written.
    let typed = work.path().join("typed.mcap");
    let entry = r#"{"entry":{"seq":1,"written_ns":5,"validity_ns":0,"priority":1.0,"writer":"x","writer_pid":1},"#;
    write_mcap(
        &typed,
        "whatisthis.Entry",
        "json",
        "text",
        &format!(r#"{entry}"kind":"int","value":7}}"#),
    );
    let out = td.bb(&["play", "--rate", "max", path(&typed)]).no_panic();
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(out.stderr.contains("declares as text"), "{out:?}");
    assert!(td.bb(&["get", "text"]).stdout.contains("none"));
    let other = work.path().join("other.mcap");
    write_mcap(&other, "sensor_msgs/Imu", "ros1", "imu", "binary");
    for cmd in ["info", "play"] {
        let out = td.bb(&[cmd, path(&other)]).no_panic();
        assert_eq!(out.code, Some(1), "{out:?}");
        assert!(out.stderr.contains("not a whatisthis recording"), "{out:?}");
    }

    assert_eq!(daemon.terminate(Duration::from_secs(10)), Some(0));
    td.assert_nothing_left();
}

/// An MCAP file of one message on `topic`, written with the `mcap` crate as any tool would.
fn write_mcap(file: &Path, schema: &str, encoding: &str, topic: &str, data: &str) {
    let out = std::io::BufWriter::new(std::fs::File::create(file).expect("create"));
    let mut w = mcap::Writer::new(out).expect("mcap writer");
    let schema_id = w.add_schema(schema, "jsonschema", b"{}").expect("schema");
    let channel = w
        .add_channel(schema_id, topic, encoding, &Default::default())
        .expect("channel");
    let header = mcap::records::MessageHeader {
        channel_id: channel,
        sequence: 1,
        log_time: 1,
        publish_time: 1,
    };
    w.write_to_known_channel(&header, data.as_bytes())
        .expect("message");
    w.finish().expect("finish");
}

/// Reads a recording with MCAP's own Python reader (every message, chunk CRCs checked) and decodes its camera
/// frames with Foxglove's published `foxglove.RawImage` (PyPI foxglove-schemas-protobuf), checking the schema the
/// file carries field by field against it; prints what it checked as JSON.
const FOXGLOVE_CHECK: &str = r#"
import json, sys
from mcap.reader import make_reader
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf import descriptor_pb2, descriptor_pool

counts, frames = {}, 0
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, validate_crcs=True)
    for schema, channel, message in reader.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if schema.name != "foxglove.RawImage":
            json.loads(message.data)
            continue
        assert schema.encoding == "protobuf", schema.encoding
        pool = descriptor_pool.DescriptorPool()
        for proto in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            pool.Add(proto)
        ours = pool.FindMessageTypeByName("foxglove.RawImage")
        for field in RawImage.DESCRIPTOR.fields:
            mine = ours.fields_by_number[field.number]
            assert (mine.name, mine.type, mine.message_type and mine.message_type.full_name) == (
                field.name, field.type, field.message_type and field.message_type.full_name), field.name
        image = RawImage.FromString(message.data)
        assert image.encoding == "rgb8" and image.step == 3 * image.width, image.encoding
        assert len(image.data) == image.step * image.height > 0, len(image.data)
        assert abs(image.timestamp.ToNanoseconds() - message.log_time) < 1000, image.timestamp
        frames += 1
    summary = reader.get_summary()
print(json.dumps({"messages": counts, "frames": frames, "summary_messages": summary.statistics.message_count}))
"#;

fn check_as_foxglove_would(file: &Path, entries: u64) {
    let python = shared::paths::cache_dir().join("venv/bin/python");
    let has = |module: &str| {
        std::process::Command::new(&python)
            .args(["-c", &format!("import {module}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !(has("mcap") && has("foxglove_schemas_protobuf")) {
        eprintln!(
            "SKIPPED the Foxglove check: {} has no mcap / foxglove-schemas-protobuf (scripts/setup installs them \
             from scripts/requirements.txt)",
            python.display()
        );
        return;
    }
    let out = std::process::Command::new(&python)
        .args(["-c", FOXGLOVE_CHECK, path(file)])
        .output()
        .expect("the venv's python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the recording does not read as MCAP and Foxglove read it:\n{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let checked: serde_json::Value = serde_json::from_str(stdout.trim()).expect("the check's JSON");
    assert_eq!(checked["frames"], 20, "{checked}");
    assert_eq!(checked["summary_messages"], entries, "{checked}");
}
