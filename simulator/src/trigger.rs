//! The dome's hardware trigger line.
//!
//! On a real rig the sync generator drives one wire that every LED
//! controller and camera listens to. Here the simulated sync generator fires
//! [`TriggerEdge`]s on a [`TriggerLine`], and each simulated device holds a
//! subscription. Tests that exercise one device family alone may fire the
//! line themselves: it is the wire, not a stand-in for any driver.

use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};

/// One rising edge of the trigger output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TriggerEdge {
    /// 0-based index of the pulse since the generator was started.
    pub index: u64,
    /// The generator's own clock at the edge.
    pub device_time_ns: u64,
}

/// A broadcast wire from the sync generator to every device.
#[derive(Debug, Default)]
pub struct TriggerLine {
    listeners: Mutex<Vec<Sender<TriggerEdge>>>,
}

impl TriggerLine {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// A new listener; it sees every edge fired after this call.
    pub fn subscribe(&self) -> Receiver<TriggerEdge> {
        let (tx, rx) = channel();
        self.listeners.lock().expect("trigger line lock").push(tx);
        rx
    }

    /// Delivers `edge` to every listener still connected.
    pub fn fire(&self, edge: TriggerEdge) {
        self.listeners
            .lock()
            .expect("trigger line lock")
            .retain(|tx| tx.send(edge).is_ok());
    }

    /// Listeners still connected.
    pub fn listener_count(&self) -> usize {
        self.listeners.lock().expect("trigger line lock").len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_listener_sees_every_later_edge() {
        let line = TriggerLine::new();
        let a = line.subscribe();
        line.fire(TriggerEdge {
            index: 0,
            device_time_ns: 10,
        });
        let b = line.subscribe();
        line.fire(TriggerEdge {
            index: 1,
            device_time_ns: 20,
        });
        assert_eq!(
            a.try_iter().map(|e| e.index).collect::<Vec<_>>(),
            vec![0, 1]
        );
        assert_eq!(b.try_iter().map(|e| e.index).collect::<Vec<_>>(), vec![1]);
        drop(a);
        line.fire(TriggerEdge {
            index: 2,
            device_time_ns: 30,
        });
        assert_eq!(line.listener_count(), 1);
    }
}
