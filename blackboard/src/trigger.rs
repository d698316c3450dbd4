//! Waking on writes and on time: triggers (an accepted write of a key) and timers, through iceoryx2 events and
//! wait sets, so an idle agent sleeps in the kernel and uses no CPU.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

use crate::error::{ipc, Result};
use crate::ipc::{self as services, TRIGGER_EVENT};
use crate::signals;

/// Wakes on accepted writes of one key.
pub struct Trigger {
    key: String,
    listener: Listener<ipc::Service>,
    _service: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

impl Trigger {
    pub(crate) fn new(node: &Node<ipc::Service>, key: &str) -> Result<Self> {
        let service = services::trigger(node, key)?;
        let listener = service
            .listener_builder()
            .create()
            .map_err(ipc(format!("create the trigger listener of {key}")))?;
        Ok(Self {
            key: key.to_owned(),
            listener,
            _service: service,
        })
    }

    /// The key.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Waits up to `timeout` for accepted writes; returns how many happened since the last wait (0 on timeout).
    pub fn wait(&self, timeout: Duration) -> Result<u64> {
        let mut count = 0;
        signals::timed_wait(&self.listener, |a| count += writes(a), timeout)?;
        Ok(count)
    }

    /// Accepted writes since the last wait, without blocking.
    pub fn poll(&self) -> Result<u64> {
        let mut count = 0;
        self.listener
            .try_wait(|a| count += writes(a))
            .map_err(ipc(format!("poll the trigger of {}", self.key)))?;
        Ok(count)
    }
}

fn writes(a: EventActivation) -> u64 {
    if a.id.as_value() == TRIGGER_EVENT {
        a.count
    } else {
        0
    }
}

/// What woke a [`Waiter`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    /// The trigger at this index (in the order added) saw this many accepted writes.
    Trigger(usize, u64),
    /// The timer at this index fired.
    Timer(usize),
}

/// What the callback of [`Waiter::run`] wants next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// Keep waiting.
    Continue,
    /// Return from `run`.
    Stop,
}

/// Waits on several triggers and timers at once — the loop of an agent.
#[derive(Default)]
pub struct Waiter {
    triggers: Vec<Trigger>,
    timers: Vec<Duration>,
}

impl Waiter {
    /// An empty waiter.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a trigger; returns its index for [`Wake::Trigger`].
    pub fn add_trigger(&mut self, trigger: Trigger) -> usize {
        self.triggers.push(trigger);
        self.triggers.len() - 1
    }

    /// The triggers added, in order: to wait on them in another waiter (one with a trigger more, say) without
    /// missing a write in between, since a trigger counts writes whether or not it is being waited on.
    pub fn into_triggers(self) -> Vec<Trigger> {
        self.triggers
    }

    /// Adds a periodic timer; returns its index for [`Wake::Timer`].
    pub fn add_timer(&mut self, period: Duration) -> usize {
        self.timers.push(period);
        self.timers.len() - 1
    }

    /// Calls `on_wake` for every wake-up until it returns [`Flow::Stop`] or SIGINT/SIGTERM arrives (then
    /// returns `Ok(())` as well: stopping on a signal is the normal end of an agent).
    pub fn run(&self, mut on_wake: impl FnMut(Wake) -> Flow) -> Result<()> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(ipc("create a wait set"))?;
        let mut trigger_guards = Vec::new();
        for t in &self.triggers {
            trigger_guards.push(
                waitset
                    .attach_notification(&t.listener)
                    .map_err(ipc(format!("wait on the trigger of {}", t.key)))?,
            );
        }
        let mut timer_guards = Vec::new();
        for &period in &self.timers {
            timer_guards.push(
                waitset
                    .attach_interval(period)
                    .map_err(ipc("attach a timer"))?,
            );
        }
        let mut failure = None;
        let result = signals::run_waitset(&waitset, |id| {
            for (i, g) in trigger_guards.iter().enumerate() {
                if id.has_event_from(g) {
                    match self.triggers[i].poll() {
                        Ok(n) if n > 0 => {
                            if on_wake(Wake::Trigger(i, n)) == Flow::Stop {
                                return CallbackProgression::Stop;
                            }
                        }
                        Ok(_) => {}
                        Err(e) => {
                            failure = Some(e);
                            return CallbackProgression::Stop;
                        }
                    }
                }
            }
            for (i, g) in timer_guards.iter().enumerate() {
                if id.has_event_from(g) && on_wake(Wake::Timer(i)) == Flow::Stop {
                    return CallbackProgression::Stop;
                }
            }
            CallbackProgression::Continue
        });
        drop(timer_guards);
        drop(trigger_guards);
        if let Some(e) = failure {
            return Err(e);
        }
        result
            .map(|_| ())
            .map_err(ipc("wait for triggers and timers"))
    }
}
