//! The LED side of a run, hardware-triggered or software-timed.
//!
//! Hardware-triggered: every bus streams its steps ahead into the
//! controllers' rings ([`RigUpload`]) and the sync generator's edges latch
//! them. Software-timed (no sync generator, or `--software-trigger`): the
//! host sets each step's levels itself, one broadcast `SET_LEVELS` per bus
//! per frame (each controller takes its own entries and darkens the rest),
//! just before the frame clock fires the cameras.

use std::sync::mpsc::{self, Sender};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use lightstage_drivers::thread::{SpawnError, spawn_with};
use std::time::{Duration, Instant};

use lightstage_drivers::led::protocol::{Message, StepLevels};
use lightstage_drivers::led::serial::SerialTransport;
use lightstage_drivers::led::{LedBus, LedError, RigUpload, SourceJob, StreamConfig};

type Bus = LedBus<SerialTransport>;

#[derive(Debug, Default)]
struct SteppedState {
    /// Frames whose levels every bus has been sent.
    applied: u64,
    dark: bool,
    failed: Option<String>,
}

enum Command {
    Apply,
    Dark,
}

/// The host-timed driver: one thread owns every bus.
pub(crate) struct SteppedLeds {
    commands: Sender<Command>,
    state: Arc<(Mutex<SteppedState>, Condvar)>,
    thread: JoinHandle<Vec<Bus>>,
}

fn lock(m: &Mutex<SteppedState>) -> std::sync::MutexGuard<'_, SteppedState> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl SteppedLeds {
    /// Fails, handing the buses back, if its thread cannot start.
    fn start(jobs: Vec<SourceJob<SerialTransport>>) -> Result<Self, (Vec<Bus>, String)> {
        let (commands, rx) = mpsc::channel::<Command>();
        let state = Arc::new((Mutex::new(SteppedState::default()), Condvar::new()));
        let shared = Arc::clone(&state);
        let started = spawn_with("led-stepped".into(), jobs, move |jobs| {
            let mut jobs = jobs;
            let dark = |jobs: &mut Vec<SourceJob<SerialTransport>>| -> Result<(), LedError> {
                for j in jobs.iter_mut() {
                    j.bus.broadcast(&Message::SetLevels(StepLevels::All(0)))?;
                }
                Ok(())
            };
            let mut failed = false;
            let mut darkened = false;
            for command in &rx {
                let result = match command {
                    Command::Apply if !failed && !darkened => jobs.iter_mut().try_for_each(|j| {
                        let levels = j.steps.next_step()?;
                        j.bus.broadcast(&Message::SetLevels(levels))
                    }),
                    Command::Apply => Ok(()),
                    Command::Dark => {
                        // No step is set after the lights went off: the
                        // step channels close, so a plan walker blocked on
                        // a full one ends (a take that ends early would
                        // otherwise wait on it for ever).
                        darkened = true;
                        for j in jobs.iter_mut() {
                            j.steps = Box::new(lightstage_drivers::led::VecSteps::new(Vec::new()));
                        }
                        dark(&mut jobs)
                    }
                };
                let (m, cv) = &*shared;
                let mut s = lock(m);
                match (&command, result) {
                    (_, Err(e)) => {
                        failed = true;
                        s.failed.get_or_insert(e.to_string());
                    }
                    (Command::Apply, Ok(())) => s.applied += 1,
                    (Command::Dark, Ok(())) => s.dark = true,
                }
                cv.notify_all();
            }
            // The run is over: nothing stays lit.
            let _ = dark(&mut jobs);
            jobs.into_iter().map(|j| j.bus).collect()
        });
        match started {
            Ok(thread) => Ok(Self {
                commands,
                state,
                thread,
            }),
            Err(SpawnError { value, error }) => Err((
                value.into_iter().map(|j| j.bus).collect(),
                format!("cannot start the LED thread: {error}"),
            )),
        }
    }

    fn wait(&self, timeout: Duration, done: impl Fn(&SteppedState) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        let (m, cv) = &*self.state;
        let mut s = lock(m);
        loop {
            if done(&s) {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            s = cv
                .wait_timeout(s, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }
}

/// Either way of driving the LEDs, behind the calls the run makes.
pub(crate) enum LedDriver {
    Streamed(RigUpload<SerialTransport>),
    Stepped(SteppedLeds),
}

impl LedDriver {
    /// The LED threads; if the stepped one cannot start, the buses come
    /// back with the reason (a streamed bus whose thread cannot start fails
    /// as a failing bus does).
    pub(crate) fn start(
        jobs: Vec<SourceJob<SerialTransport>>,
        stepped: bool,
    ) -> Result<Self, (Vec<Bus>, String)> {
        if stepped {
            SteppedLeds::start(jobs).map(Self::Stepped)
        } else {
            Ok(Self::Streamed(RigUpload::start_sources(
                jobs,
                StreamConfig::default(),
            )))
        }
    }

    /// Hardware-triggered: blocks until every controller holds `step`.
    pub(crate) fn wait_ready(&self, step: u64, timeout: Duration) -> Result<(), String> {
        match self {
            Self::Streamed(u) => u.wait_ready(step, timeout).map_err(|e| e.to_string()),
            Self::Stepped(_) => Ok(()),
        }
    }

    /// Software-timed: sets frame `frame`'s levels on every bus (frames in
    /// order), waiting at most `timeout`.
    pub(crate) fn apply(&self, frame: u64, timeout: Duration) -> Result<(), String> {
        match self {
            Self::Streamed(_) => Ok(()),
            Self::Stepped(s) => {
                s.commands
                    .send(Command::Apply)
                    .map_err(|_| "the LED thread stopped".to_string())?;
                if s.wait(timeout, |st| st.applied > frame || st.failed.is_some()) {
                    match lock(&s.state.0).failed.clone() {
                        Some(e) => Err(e),
                        None => Ok(()),
                    }
                } else {
                    Err(format!(
                        "frame {frame}: the LED levels were not set within {} ms",
                        timeout.as_millis()
                    ))
                }
            }
        }
    }

    /// A bus failure, if one happened.
    pub(crate) fn failure(&self) -> Option<String> {
        match self {
            Self::Streamed(u) => match u.wait_ready(0, Duration::ZERO) {
                Err(LedError::Stopped { bus, message }) => Some(lightstage_schemas::name_once(
                    &format!("bus {bus}"),
                    &message,
                )),
                _ => None,
            },
            Self::Stepped(s) => lock(&s.state.0).failed.clone(),
        }
    }

    /// Every output off now.
    pub(crate) fn abort(&self) {
        match self {
            Self::Streamed(u) => u.abort(),
            Self::Stepped(s) => {
                let _ = s.commands.send(Command::Dark);
            }
        }
    }

    /// Waits until every bus confirmed the lights are off (after
    /// [`LedDriver::abort`]).
    pub(crate) fn wait_dark(&self, timeout: Duration) -> bool {
        match self {
            Self::Streamed(u) => u.wait_finished(timeout),
            Self::Stepped(s) => s.wait(timeout, |st| st.dark),
        }
    }

    /// Ends the run and hands the buses back; a failure is reported.
    pub(crate) fn join(self) -> (Vec<Bus>, Option<String>) {
        match self {
            Self::Streamed(u) => {
                u.stop();
                match u.join() {
                    Ok(results) => (results.into_iter().map(|(bus, _)| bus).collect(), None),
                    Err(e) => (Vec::new(), Some(e.to_string())),
                }
            }
            Self::Stepped(s) => {
                let failed = lock(&s.state.0).failed.clone();
                drop(s.commands);
                match s.thread.join() {
                    Ok(buses) => (buses, failed),
                    Err(_) => (Vec::new(), Some("the LED thread panicked".into())),
                }
            }
        }
    }
}
