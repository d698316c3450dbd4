//! A recorded teaching session replayed with live agents: the replay scenario (the paper's Fig. 7 dialogue) runs
//! with every agent that takes part in it while `bb record` records the blackboard; then `bb play` writes only the
//! recording's camera and listener writes into a fresh domain where perception, the transcriber and the
//! controller run live again — and they must give the same 11 replies.
//!
//! Needs the model cache and the scenario (`scripts/setup` makes both).

use std::path::{Path, PathBuf};
use std::time::Duration;

use harness::{scenario_dir, scenario_sources, wait_for_log, Proc, TestDomain};

fn path(p: &Path) -> String {
    p.to_str().expect("UTF-8 path").to_owned()
}

fn tail(log: &Path) -> String {
    harness::log_tail(log, 30)
}

/// One domain's run: its daemon, the agents that run live, their logs.
struct Run {
    td: TestDomain,
    daemon: Proc,
    agents: Vec<Proc>,
    logs: PathBuf,
}

impl Run {
    /// Starts the daemon, perception, the transcriber and a controller with an empty memory whose voice goes to
    /// files in `voice`, and waits until their models are loaded (the scenario is paced in real time).
    fn start(td: TestDomain, work: &Path, voice: &Path) -> Self {
        let logs = work.join(td.name());
        std::fs::create_dir_all(&logs).expect("log dir");
        let daemon = td.start_daemon();
        let mut run = Self {
            td,
            daemon,
            agents: Vec::new(),
            logs,
        };
        let memory = path(&run.logs.join("memory.json"));
        let voice = format!("file:{}", path(voice));
        run.spawn("perception", &[]);
        run.spawn("transcriber", &[]);
        run.spawn("controller", &["--memory", &memory, "--voice", &voice]);
        for (name, ready) in [
            ("perception", "→ `features`"),
            ("transcriber", "transcribing `audio`"),
            ("controller", "listening for commands"),
        ] {
            assert!(
                wait_for_log(&run.log(name), ready, Duration::from_secs(120)),
                "{name} did not get ready:\n{}",
                tail(&run.log(name))
            );
        }
        run
    }

    fn log(&self, name: &str) -> PathBuf {
        self.logs.join(format!("{name}.log"))
    }

    fn spawn(&mut self, name: &str, args: &[&str]) {
        let p = self.td.spawn_logged(name, args, &self.log(name));
        self.agents.push(p);
    }

    /// Starts the follower judging the scenario and waits until it watches.
    fn follow(&self, scenario: &Path) -> Proc {
        let scenario = path(&scenario.join("scenario.json"));
        let args = ["--scenario", scenario.as_str(), "--json", "--settle", "4"];
        let p = self
            .td
            .spawn_logged("dialogue", &args, &self.log("dialogue"));
        assert!(
            wait_for_log(&self.log("dialogue"), "following", Duration::from_secs(30)),
            "the follower did not start:\n{}",
            tail(&self.log("dialogue"))
        );
        p
    }

    /// The replies the follower judged, one per step; fails unless every one was right.
    fn replies(&self, mut follower: Proc) -> Vec<String> {
        let (code, out) = follower.finish(Duration::from_secs(240));
        let report: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| {
            panic!(
                "the follower printed no report ({e}; exit {code:?}):\n{out}\ncontroller:\n{}",
                tail(&self.log("controller"))
            )
        });
        let judgement = &report["judgement"];
        assert_eq!(
            (judgement["passed"].as_bool(), code),
            (Some(true), Some(0)),
            "the dialogue of {} went wrong: {judgement:#}\ncontroller:\n{}\ntranscriber:\n{}",
            self.td.name(),
            tail(&self.log("controller")),
            tail(&self.log("transcriber"))
        );
        let steps = judgement["steps"].as_array().expect("judged steps");
        steps.iter().map(|s| s["got"].to_string()).collect()
    }

    /// Stops every agent (each must end cleanly), the daemon last, and checks nothing is left in /dev/shm.
    fn stop(mut self) {
        for mut agent in std::mem::take(&mut self.agents) {
            let name = agent.name.clone();
            assert_eq!(
                agent.terminate(Duration::from_secs(10)),
                Some(0),
                "{name} did not stop cleanly:\n{}",
                tail(&self.log(&name))
            );
        }
        assert_eq!(self.daemon.terminate(Duration::from_secs(10)), Some(0));
        self.td.assert_nothing_left();
    }
}

#[test]
fn a_recorded_session_replayed_into_live_agents_gets_the_same_replies() {
    let scenario = scenario_dir();
    let work = tempfile::tempdir().expect("temp dir");
    let voice = work.path().join("voice");
    std::fs::create_dir_all(&voice).expect("voice dir");
    let recording = work.path().join("session.mcap");

    // The session, as `scripts/demo --replay --once --record` runs it: the camera shows the scenario's images
    // and the listener plays its speech (the robot's voice goes to files nobody hears, as in the demo's replay;
    // tests/e2e_dialogue.rs is the one that mixes it back in), everything recorded.
    let mut live = Run::start(TestDomain::new("recdia"), work.path(), &voice);
    let recording_arg = path(&recording);
    live.spawn("bb", &["record", "-o", &recording_arg, "--json"]);
    assert!(
        wait_for_log(&live.log("bb"), "recording ", Duration::from_secs(20)),
        "the recorder did not start:\n{}",
        tail(&live.log("bb"))
    );
    let follower = live.follow(&scenario);
    let media = scenario_sources(&scenario);
    live.spawn("camera", &media.camera_args("5"));
    live.spawn("listener", &["--source", &media.wavs, "--gap", "0"]);
    let recorded = live.replies(follower);
    assert_eq!(recorded.len(), 11, "{recorded:?}");

    let recorder = live
        .agents
        .iter()
        .position(|p| p.name == "bb")
        .expect("recorder");
    let mut recorder = live.agents.remove(recorder);
    recorder.signal(libc::SIGINT);
    let (code, out) = recorder.finish(Duration::from_secs(20));
    let summary: serde_json::Value = serde_json::from_str(out.trim())
        .unwrap_or_else(|e| panic!("no summary ({e}):\n{out}\n{}", tail(&live.log("bb"))));
    assert_eq!(
        (code, &summary["missed"]),
        (Some(0), &0.into()),
        "{summary}"
    );
    live.stop();

    // The recording's camera and listener into a fresh domain; everything that reacts to them runs live.
    let replay = Run::start(TestDomain::new("recplay"), work.path(), &voice);
    let follower = replay.follow(&scenario);
    let played = replay.td.bb(&[
        "play",
        &recording_arg,
        "--keys",
        "camera,audio,audio/candidate",
        "--writers",
        "camera,listener",
    ]);
    assert_eq!(played.code, Some(0), "{played:?}");
    assert!(played.stdout.contains("0 refused"), "{}", played.stdout);
    assert_eq!(replay.replies(follower), recorded);
    replay.stop();
}
