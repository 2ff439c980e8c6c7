//! Spawning a thread that may fail without losing what it was handed.
//!
//! `std::thread::spawn` panics when the host cannot start a thread (a
//! process or cgroup limit); `Builder::spawn` returns the error but drops
//! the closure, and with it the device it owned. [`spawn_with`] hands the
//! value over only once the thread exists, so on failure the caller gets
//! it back: a bus or a camera is never lost to a failed spawn.

use std::sync::mpsc::sync_channel;
use std::thread::JoinHandle;

/// A thread that did not start, and the value it would have owned.
#[derive(Debug)]
pub struct SpawnError<T> {
    pub value: T,
    pub error: std::io::Error,
}

/// Runs `f(value)` on a new thread named `name`.
pub fn spawn_with<T, R, F>(name: String, value: T, f: F) -> Result<JoinHandle<R>, SpawnError<T>>
where
    T: Send + 'static,
    R: Send + 'static,
    F: FnOnce(T) -> R + Send + 'static,
{
    let (tx, rx) = sync_channel::<T>(1);
    let spawned = std::thread::Builder::new().name(name).spawn(move || {
        // Sent right after the spawn succeeds, before anything else.
        let Ok(value) = rx.recv() else {
            unreachable!("spawn_with sends the value once the thread exists")
        };
        f(value)
    });
    match spawned {
        Ok(handle) => match tx.send(value) {
            Ok(()) => Ok(handle),
            // The thread holds the receiver until it has the value.
            Err(_) => unreachable!("the new thread waits for its value"),
        },
        Err(error) => Err(SpawnError { value, error }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_thread_gets_the_value() {
        let h = spawn_with("t".into(), vec![1, 2, 3], |v| v.iter().sum::<i32>()).unwrap();
        assert_eq!(h.join().unwrap(), 6);
    }
}
