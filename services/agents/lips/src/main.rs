//! `lips`: the agent that moves the robot's mouth. A 0.25 s timer (and a trigger on `speaking`, so speech that
//! starts or stops shows at once) drives [`lips::Lips`]; every tick writes the `face` entry with a short
//! validity, so the face goes away when this agent does.

use std::process::ExitCode;
use std::time::Duration;

use blackboard::{agent, AgentArgs, Flow, Space, Waiter, Wake};
use clap::Parser;
use lips::{Lips, TICK_SECONDS};
use shared::{keys, Value};

/// Moves the robot's mouth while it speaks: writes `face` from `speaking` every 0.25 s.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    common: AgentArgs,
    /// Priority of the `face` writes.
    #[arg(long, default_value_t = 1.0)]
    priority: f64,
}

fn main() -> ExitCode {
    agent::exit("lips", run(&Args::parse()))
}

fn run(args: &Args) -> anyhow::Result<()> {
    let Some(space) = agent::start("lips", &args.common)?.connect()? else {
        return Ok(());
    };
    tracing::info!("lips: writing {} every {TICK_SECONDS} s", keys::FACE);

    let mut waiter = Waiter::new();
    waiter.add_timer(Duration::from_secs_f64(TICK_SECONDS));
    waiter.add_trigger(space.trigger(keys::SPEAKING)?);
    let mut lips = Lips::new();
    waiter.run(|wake| {
        let speaking = speaking(&space);
        match wake {
            Wake::Timer(_) => lips.tick(speaking),
            Wake::Trigger(..) => lips.speaking_changed(speaking),
        };
        write_face(&space, &lips, args.priority);
        Flow::Continue
    })?;
    tracing::info!("lips: stopped");
    Ok(())
}

fn speaking(space: &Space) -> bool {
    matches!(space.read(keys::SPEAKING), Ok(Some(Value::Bool(true))))
}

fn write_face(space: &Space, lips: &Lips, priority: f64) {
    // Lips owns the mouth only; an expression set by another agent is carried over.
    let expression = match space.read(keys::FACE) {
        Ok(Some(Value::Face(f))) => f.expression,
        _ => 0,
    };
    match space
        .with(keys::validity(keys::FACE), priority)
        .write(keys::FACE, lips.face(expression))
    {
        Ok(outcome) if !outcome.accepted() => {
            tracing::debug!("face held by a higher-priority writer: {outcome:?}")
        }
        Ok(_) => {}
        // The daemon may be restarting; the next tick tries again.
        Err(e) => tracing::warn!("cannot write {}: {e}", keys::FACE),
    }
}
