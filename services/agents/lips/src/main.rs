//! `lips`: the agent that moves the robot's mouth. A 0.25 s timer (and a trigger on `speaking`, so speech that
//! starts or stops shows at once) drives [`lips::Lips`]; every tick writes the `face` entry with a short
//! validity, so the face goes away when this agent does.

use std::time::Duration;

use anyhow::Context;
use blackboard::{Flow, Space, Waiter, Wake};
use clap::Parser;
use lips::{Lips, FACE_VALIDITY, TICK_SECONDS};
use shared::{keys, Domain, Value};

/// Moves the robot's mouth while it speaks: writes `face` from `speaking` every 0.25 s.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Isolation domain; default: $WHATISTHIS_DOMAIN or "default".
    #[arg(long)]
    domain: Option<String>,
    /// Priority of the `face` writes.
    #[arg(long, default_value_t = 1.0)]
    priority: f64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    blackboard::logging::init("lips");
    let domain = Domain::resolve(args.domain.as_deref())?;
    let space = match Space::builder("lips").domain(domain.clone()).open() {
        Ok(s) => s,
        // SIGINT/SIGTERM while waiting for the daemon is a normal end.
        Err(blackboard::Error::Interrupted) => return Ok(()),
        Err(e) => {
            return Err(e).with_context(|| format!("cannot connect to the blackboard of {domain}"))
        }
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
        .with(Some(FACE_VALIDITY), priority)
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
