//! The paper's Fig. 7 dialogue end to end, with every real process: the blackboard daemon, the camera showing
//! the replay scenario's photos, perception (the default model through ONNX Runtime), the listener replaying the
//! scenario's espeak-ng recordings, the transcriber (Whisper tiny.en through whisper.cpp), the controller, lips
//! and the viewer — and `dialogue`, the follower `scripts/demo --replay --once` uses, judging every reply.
//!
//! The controller's voice is written to files that the listener mixes back into what it hears, as a microphone
//! beside a loudspeaker would: the robot must not react to its own voice (the guard on `audio` refuses it).
//!
//! Needs the model cache and the scenario (`scripts/setup` makes both).

use std::path::Path;
use std::time::Duration;

use harness::{scenario_dir, scenario_sources, wait_for_log, Proc, TestDomain};

#[test]
fn fig7_dialogue_with_every_real_process() {
    let scenario = scenario_dir();
    let td = TestDomain::new("e2e");
    let work = tempfile::tempdir().expect("temp dir");
    let logs = work.path().join("logs");
    let voice = work.path().join("voice");
    std::fs::create_dir_all(&logs).expect("log dir");
    std::fs::create_dir_all(&voice).expect("voice dir");
    let log = |name: &str| logs.join(format!("{name}.log"));
    let path = |p: &Path| p.to_str().expect("UTF-8 path").to_owned();

    let daemon = td.start_daemon();
    let memory = path(&work.path().join("memory.json"));
    let voice_arg = format!("file:{}", path(&voice));
    let mut agents: Vec<Proc> = vec![
        td.spawn_logged("perception", &[], &log("perception")),
        td.spawn_logged("transcriber", &[], &log("transcriber")),
        td.spawn_logged(
            "controller",
            &["--memory", &memory, "--voice", &voice_arg],
            &log("controller"),
        ),
        td.spawn_logged("lips", &[], &log("lips")),
        td.spawn_logged("viewer", &["--port", "0"], &log("viewer")),
    ];
    // The scenario is paced in real time: start showing and speaking only once the models are loaded.
    for (name, ready) in [
        ("perception", "→ `features`"),
        ("transcriber", "transcribing `audio`"),
        ("controller", "listening for commands"),
    ] {
        assert!(
            wait_for_log(&log(name), ready, Duration::from_secs(120)),
            "{name} did not get ready:\n{}",
            harness::log_tail(&log(name), 20)
        );
    }
    let scenario_file = path(&scenario.join("scenario.json"));
    let mut follower = td.spawn_logged(
        "dialogue",
        &["--scenario", &scenario_file, "--json", "--settle", "4"],
        &log("dialogue"),
    );
    // The follower must be watching before the first utterance.
    assert!(
        wait_for_log(&log("dialogue"), "following", Duration::from_secs(30)),
        "the follower did not start:\n{}",
        harness::log_tail(&log("dialogue"), 20)
    );

    // Each image is shown for as long as its step's recording lasts, so picture and speech stay in step.
    let media = scenario_sources(&scenario);
    let echo = path(&voice);
    agents.push(td.spawn_logged("camera", &media.camera_args("5"), &log("camera")));
    agents.push(td.spawn_logged(
        "listener",
        &["--source", &media.wavs, "--gap", "0", "--echo-dir", &echo],
        &log("listener"),
    ));

    let (code, out) = follower.finish(Duration::from_secs(240));
    let report: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| {
        panic!(
            "the follower printed no report ({e}; exit {code:?}):\n{out}\ncontroller:\n{}\nlistener:\n{}",
            harness::log_tail(&log("controller"), 30),
            harness::log_tail(&log("listener"), 30)
        )
    });
    let judgement = &report["judgement"];
    let mut table = String::new();
    for s in judgement["steps"].as_array().into_iter().flatten() {
        table.push_str(&format!(
            "{:>2} said {:<24} heard {:<28} replied {:<24} {}\n",
            s["step"],
            s["say"].as_str().unwrap_or(""),
            s["heard"].to_string(),
            s["got"].to_string(),
            if s["right"] == true { "right" } else { "WRONG" }
        ));
    }
    eprintln!("{table}answer latency: {}\n", report["answer_latency_ms"]);
    assert_eq!(
        judgement["passed"],
        true,
        "the dialogue went wrong:\n{table}extra: {}\ncontroller log:\n{}\nlistener log:\n{}",
        judgement["extra"],
        harness::log_tail(&log("controller"), 40),
        harness::log_tail(&log("listener"), 40)
    );
    assert_eq!(code, Some(0), "the follower judged the run as failed");

    // The robot's replies were heard by the listener and refused by the guard, not answered.
    let heard_itself = std::fs::read_to_string(log("listener")).unwrap_or_default();
    assert!(
        heard_itself.contains("held at priority"),
        "the listener never heard the robot's voice, so the echo was not tested:\n{}",
        harness::log_tail(&log("listener"), 30)
    );

    for mut agent in agents {
        let name = agent.name.clone();
        assert_eq!(
            agent.terminate(Duration::from_secs(10)),
            Some(0),
            "{name} did not stop cleanly on SIGTERM:\n{}",
            harness::log_tail(&log(&name), 20)
        );
    }
    let mut daemon = daemon;
    assert_eq!(daemon.terminate(Duration::from_secs(10)), Some(0));
    assert_eq!(td.shm_files(), Vec::<String>::new(), "left in /dev/shm");
}
