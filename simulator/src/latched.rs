//! The latched log: what every LED controller actually latched at each
//! trigger edge. It is the ground truth tests compare with the plan.
//!
//! Bounded: it keeps the newest [`DEFAULT_CAPACITY_EDGES`] edges (three
//! minutes at 90 fps; [`LatchedLog::set_capacity`]) and drops older ones,
//! counted. A bus's wiring (light, address, channel of each output) is
//! stored once; an edge holds only each output's level, about 2 bytes a
//! light, so the default window costs some 16 MB on the 460-light dome.
//! Once the window is full, an edge reuses the buffers of the one it
//! pushes out: a long take allocates nothing here per edge, which would
//! otherwise interleave three-minute-lived blocks with the pipeline's
//! short-lived ones and fragment the allocator's arenas (issue 18).
//!
//! A simulated controller records through a [`Recorder`], which never
//! waits for the log's lock: 140 camera threads read the log at every
//! edge, and on two cores one of them is often preempted while holding
//! the lock. A controller blocked behind it missed its bus's 250 ms reply
//! (issue 27). The recorder keeps what it could not record and records it
//! at its next chance; readers of past edges first wait (bounded) for
//! such records, so they see everything latched before they asked.

use std::collections::{BTreeMap, VecDeque};
use std::sync::TryLockError;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// One channel's output after a trigger edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LatchedChannel {
    /// The light wired to this channel, if the calibration names one.
    pub light: Option<u32>,
    pub bus: u16,
    pub address: u8,
    pub channel: u8,
    /// Level code, `0..=65535` of full drive.
    pub level: u16,
}

/// What records an edge: an RS-485 bus's controllers, or one universe of
/// a DMX output (the two number spaces overlap, so they are kept apart).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Latcher {
    Bus(u16),
    Universe { output: usize, universe: u16 },
}

/// Edges the log keeps unless told otherwise.
pub const DEFAULT_CAPACITY_EDGES: usize = 16_384;

/// Where each of a latcher's outputs goes: (light, bus, address, channel).
type Layout = Arc<[(Option<u32>, u16, u8, u8)]>;

/// What one bus (or universe) latched at an edge: its outputs' levels in
/// the order of its layout.
#[derive(Debug)]
struct Record {
    latcher: Latcher,
    layout: Layout,
    levels: Vec<u16>,
}

#[derive(Debug, Default)]
struct Trigger {
    /// One per bus (and DMX universe) that has latched this edge.
    records: Vec<Record>,
    /// Controllers whose ring was empty at this edge.
    underruns: Vec<(u16, u8)>,
}

impl Trigger {
    fn has(&self, latcher: Latcher) -> bool {
        self.records.iter().any(|r| r.latcher == latcher)
    }

    fn buses(&self) -> usize {
        self.records.len()
    }

    /// Every output, sorted as [`LatchedChannel`] sorts (by light first).
    fn channels(&self, lit_only: bool) -> Vec<LatchedChannel> {
        let mut out: Vec<LatchedChannel> = self
            .records
            .iter()
            .flat_map(|r| r.layout.iter().zip(r.levels.iter()))
            .filter(|(_, level)| !lit_only || **level > 0)
            .map(|(&(light, bus, address, channel), &level)| LatchedChannel {
                light,
                bus,
                address,
                channel,
                level,
            })
            .collect();
        out.sort_unstable();
        out
    }
}

/// Spare buffers kept for reuse: enough for the edges one record can
/// push out, never a second window.
const SPARE_TRIGGERS: usize = 4;
const SPARE_LEVELS: usize = 64;

#[derive(Debug)]
struct Edges {
    /// Edges by trigger index, ascending (they arrive nearly in order, so
    /// a new one goes at or near the back).
    by_index: VecDeque<(u64, Trigger)>,
    /// Each latcher's last layout, shared by its records.
    layouts: Vec<(Latcher, Layout)>,
    capacity: usize,
    dropped: u64,
    /// Emptied edges and level buffers, their capacity kept.
    spare_triggers: Vec<Trigger>,
    spare_levels: Vec<Vec<u16>>,
    /// The channels of the record being split.
    scratch: Vec<LatchedChannel>,
}

impl Default for Edges {
    fn default() -> Self {
        let mut edges = Self {
            by_index: VecDeque::new(),
            layouts: Vec::new(),
            capacity: DEFAULT_CAPACITY_EDGES,
            dropped: 0,
            spare_triggers: Vec::new(),
            spare_levels: Vec::new(),
            scratch: Vec::new(),
        };
        edges.reserve_exactly_the_window();
        edges
    }
}

impl Edges {
    fn position(&self, trigger: u64) -> Result<usize, usize> {
        self.by_index.binary_search_by_key(&trigger, |(t, _)| *t)
    }

    fn get(&self, trigger: u64) -> Option<&Trigger> {
        self.position(trigger).ok().map(|i| &self.by_index[i].1)
    }

    /// The edge `trigger`, added (from a spare) if absent.
    fn entry(&mut self, trigger: u64) -> &mut Trigger {
        let i = match self.position(trigger) {
            Ok(i) => i,
            Err(i) => {
                let fresh = self.spare_triggers.pop().unwrap_or_default();
                self.by_index.insert(i, (trigger, fresh));
                i
            }
        };
        &mut self.by_index[i].1
    }

    /// Keeps an emptied edge's buffers for the next ones.
    fn recycle(&mut self, mut edge: Trigger) {
        for r in edge.records.drain(..) {
            if self.spare_levels.len() < SPARE_LEVELS {
                self.spare_levels.push(r.levels);
            }
        }
        edge.underruns.clear();
        if self.spare_triggers.len() < SPARE_TRIGGERS {
            self.spare_triggers.push(edge);
        }
    }

    /// Drops edge `trigger` and every later one.
    fn truncate_from(&mut self, trigger: u64) {
        let at = self.position(trigger).unwrap_or_else(|i| i);
        while self.by_index.len() > at {
            let (_, edge) = self.by_index.pop_back().expect("len > at");
            self.recycle(edge);
        }
    }

    /// An empty spare buffer for `len` levels: the smallest that holds
    /// them, else one grown to exactly `len`. Buses differ in size, and
    /// growing a buffer by doubling each time a small one meets a larger
    /// bus would let the window's buffers creep towards twice their need.
    fn spare_level_buffer(&mut self, len: usize) -> Vec<u16> {
        let best = (self.spare_levels.iter().enumerate())
            .filter(|(_, b)| b.capacity() >= len)
            .min_by_key(|(_, b)| b.capacity())
            .map(|(i, _)| i);
        let mut buffer = match best {
            Some(i) => self.spare_levels.swap_remove(i),
            None => self.spare_levels.pop().unwrap_or_default(),
        };
        buffer.clear();
        buffer.reserve_exact(len);
        buffer
    }

    /// `channels` split into the latcher's layout (interned) and levels.
    fn split(&mut self, latcher: Latcher, channels: &[LatchedChannel]) -> (Layout, Vec<u16>) {
        let mut levels = self.spare_level_buffer(channels.len());
        levels.extend(channels.iter().map(|c| c.level));
        let same = |l: &Layout| {
            l.len() == channels.len()
                && l.iter()
                    .zip(channels)
                    .all(|(&(light, bus, address, channel), c)| {
                        (light, bus, address, channel) == (c.light, c.bus, c.address, c.channel)
                    })
        };
        if let Some((_, layout)) = self.layouts.iter().find(|(l, _)| *l == latcher)
            && same(layout)
        {
            return (Arc::clone(layout), levels);
        }
        let layout: Layout = channels
            .iter()
            .map(|c| (c.light, c.bus, c.address, c.channel))
            .collect();
        self.layouts.retain(|(l, _)| *l != latcher);
        self.layouts.push((latcher, Arc::clone(&layout)));
        (layout, levels)
    }

    /// Room for the window plus the edge that arrives before the oldest
    /// goes, and no more: left to itself the ring doubles when the window
    /// first fills, then touches the unused half page by page as it turns
    /// (about 1 MB of resident memory over the next three minutes).
    fn reserve_exactly_the_window(&mut self) {
        let slots = self.capacity.saturating_add(1);
        self.by_index.shrink_to(slots);
        self.by_index
            .reserve_exact(slots.saturating_sub(self.by_index.len()));
    }

    /// Oldest edges out while there are more than the capacity.
    fn trim(&mut self) {
        while self.by_index.len() > self.capacity {
            let (_, edge) = self.by_index.pop_front().expect("over capacity");
            self.recycle(edge);
            self.dropped += 1;
        }
    }
}

#[derive(Debug, Default)]
pub struct LatchedLog {
    triggers: Mutex<Edges>,
    changed: Condvar,
    /// Buses that record every edge (0: unknown). When known, waiters are
    /// woken once per complete edge instead of once per bus record: with
    /// 140 cameras waiting and 8 buses, that is 140 wake-ups an edge, not
    /// 1120.
    expected_buses: AtomicUsize,
    /// Waiters for fewer than `expected_buses` buses: while there are any,
    /// every record wakes everyone.
    partial_waiters: AtomicUsize,
    /// Records [`Recorder`]s hold because the lock was busy.
    unrecorded: AtomicUsize,
    /// Readers waiting for `unrecorded` to reach 0.
    settle_waiters: AtomicUsize,
}

/// Longest a reader of past edges waits for records a [`Recorder`] still
/// holds. A recorder records at its next loop (within a millisecond of
/// the lock coming free), so this is only reached if one has stopped.
pub const SETTLE_TIMEOUT: Duration = Duration::from_secs(2);

/// One bus's record, waiting for the log's lock.
#[derive(Debug)]
struct Pending {
    trigger: u64,
    channels: Vec<LatchedChannel>,
    underruns: Vec<u8>,
}

/// How a latcher that must never block (a simulated controller's loop,
/// which answers its bus in real time) records into a [`LatchedLog`]:
/// records go in at once when the lock is free, else at the next
/// [`Recorder::record`] or [`Recorder::flush`], in order.
#[derive(Debug)]
pub struct Recorder {
    log: Arc<LatchedLog>,
    bus: u16,
    pending: VecDeque<Pending>,
}

impl Recorder {
    pub fn new(log: Arc<LatchedLog>, bus: u16) -> Self {
        Self {
            log,
            bus,
            pending: VecDeque::new(),
        }
    }

    pub fn log(&self) -> &Arc<LatchedLog> {
        &self.log
    }

    /// Records (or keeps, if the lock is busy) what the bus latched at
    /// edge `trigger`. Never waits for the lock.
    pub fn record(&mut self, trigger: u64, channels: Vec<LatchedChannel>, underruns: Vec<u8>) {
        self.log.unrecorded.fetch_add(1, Ordering::SeqCst);
        self.pending.push_back(Pending {
            trigger,
            channels,
            underruns,
        });
        self.flush();
    }

    /// Records what is kept, if the lock is free right now.
    pub fn flush(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let mut t = match self.log.triggers.try_lock() {
            Ok(t) => t,
            Err(TryLockError::Poisoned(p)) => p.into_inner(),
            Err(TryLockError::WouldBlock) => return,
        };
        let mut wake = false;
        let recorded = self.pending.len();
        for p in self.pending.drain(..) {
            let underruns = p.underruns.into_iter().map(|a| (self.bus, a));
            wake |= self.log.record_locked(
                &mut t,
                p.trigger,
                Latcher::Bus(self.bus),
                p.channels,
                underruns,
            );
        }
        self.log.unrecorded.fetch_sub(recorded, Ordering::SeqCst);
        drop(t);
        if wake || self.log.settle_waiters.load(Ordering::SeqCst) > 0 {
            self.log.changed.notify_all();
        }
    }

    /// Records not yet in the log.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // What it still holds will never be recorded: readers must not
        // wait for it.
        let n = self.pending.len();
        if n > 0 {
            self.log.unrecorded.fetch_sub(n, Ordering::SeqCst);
            self.log.changed.notify_all();
        }
    }
}

impl LatchedLog {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Records what one bus's controllers latched at edge `trigger`.
    pub fn record_bus(
        &self,
        trigger: u64,
        bus: u16,
        channels: impl IntoIterator<Item = LatchedChannel>,
        underruns: impl IntoIterator<Item = u8>,
    ) {
        let underruns = underruns.into_iter().map(|a| (bus, a));
        self.record(trigger, Latcher::Bus(bus), channels, underruns);
    }

    /// Records what one universe of DMX output `output` latched at edge
    /// `trigger` (its channels name the universe as their bus).
    pub fn record_universe(
        &self,
        trigger: u64,
        output: usize,
        universe: u16,
        channels: impl IntoIterator<Item = LatchedChannel>,
    ) {
        let latcher = Latcher::Universe { output, universe };
        self.record(trigger, latcher, channels, std::iter::empty());
    }

    fn record(
        &self,
        trigger: u64,
        bus: Latcher,
        channels: impl IntoIterator<Item = LatchedChannel>,
        underruns: impl IntoIterator<Item = (u16, u8)>,
    ) {
        let mut t = self.lock();
        if self.record_locked(&mut t, trigger, bus, channels, underruns) {
            self.changed.notify_all();
        }
    }

    /// Records one latcher's edge; true if waiters should be woken.
    fn record_locked(
        &self,
        t: &mut Edges,
        trigger: u64,
        bus: Latcher,
        channels: impl IntoIterator<Item = LatchedChannel>,
        underruns: impl IntoIterator<Item = (u16, u8)>,
    ) -> bool {
        // The generator counts edges from each start, so a bus recording an
        // edge it has recorded before has begun a new pulse train: every
        // bus's record from that edge on belongs to the last one.
        if t.get(trigger).is_some_and(|e| e.has(bus)) {
            t.truncate_from(trigger);
        }
        let mut scratch = std::mem::take(&mut t.scratch);
        scratch.clear();
        scratch.extend(channels);
        let (layout, levels) = t.split(bus, &scratch);
        t.scratch = scratch;
        let entry = t.entry(trigger);
        entry.records.push(Record {
            latcher: bus,
            layout,
            levels,
        });
        entry.underruns.extend(underruns);
        let buses = entry.buses();
        t.trim();
        let expected = self.expected_buses.load(Ordering::Relaxed);
        expected == 0 || buses >= expected || self.partial_waiters.load(Ordering::Relaxed) > 0
    }

    /// Buses that record every edge, 0 if not declared.
    pub fn expected_buses(&self) -> usize {
        self.expected_buses.load(Ordering::Relaxed)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Edges> {
        self.triggers.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The lock, once every record a [`Recorder`] held when this was
    /// called is in (at most [`SETTLE_TIMEOUT`]).
    fn settled(&self) -> std::sync::MutexGuard<'_, Edges> {
        let mut t = self.lock();
        if self.unrecorded.load(Ordering::SeqCst) == 0 {
            return t;
        }
        let deadline = Instant::now() + SETTLE_TIMEOUT;
        // Counted under the lock: a recorder flushing after this sees it.
        self.settle_waiters.fetch_add(1, Ordering::SeqCst);
        while self.unrecorded.load(Ordering::SeqCst) > 0 {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            t = self
                .changed
                .wait_timeout(t, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        self.settle_waiters.fetch_sub(1, Ordering::SeqCst);
        t
    }

    /// Holds the log's lock for `duration`, as a camera thread preempted
    /// while reading the log does on a loaded host; `held` runs once the
    /// lock is taken, `releasing` just before it is let go. For tests of
    /// what must never wait for it.
    pub fn hold_lock_for(&self, duration: Duration, held: impl FnOnce(), releasing: impl FnOnce()) {
        let t = self.lock();
        held();
        let until = Instant::now() + duration;
        // Not synchronisation: the point is to keep the lock this long.
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            std::thread::sleep(left);
        }
        releasing();
        drop(t);
    }

    /// Records [`Recorder`]s hold because the lock was busy.
    pub fn unrecorded(&self) -> usize {
        self.unrecorded.load(Ordering::SeqCst)
    }

    /// Declares how many buses (and DMX universes) record every edge.
    pub fn set_expected_buses(&self, buses: usize) {
        // Under the lock, so no waiter checks between the store and its wait.
        let _t = self.lock();
        self.expected_buses.store(buses, Ordering::Relaxed);
        self.changed.notify_all();
    }

    /// Keeps at most `edges` edges (at least 1), the oldest dropped first.
    pub fn set_capacity(&self, edges: usize) {
        let mut t = self.lock();
        t.capacity = edges.max(1);
        t.trim();
        t.reserve_exactly_the_window();
    }

    /// Edges dropped to keep within the capacity.
    pub fn dropped_edges(&self) -> u64 {
        self.settled().dropped
    }

    /// Every channel at edge `trigger` (lit or not), sorted by light.
    pub fn levels_at(&self, trigger: u64) -> Vec<LatchedChannel> {
        let t = self.settled();
        t.get(trigger)
            .map(|e| e.channels(false))
            .unwrap_or_default()
    }

    /// The lit lights at edge `trigger` and their level codes.
    pub fn lit_at(&self, trigger: u64) -> BTreeMap<u32, u16> {
        self.levels_at(trigger)
            .into_iter()
            .filter(|c| c.level > 0)
            .filter_map(|c| c.light.map(|l| (l, c.level)))
            .collect()
    }

    /// The lit lights at edge `trigger` and their level codes, sorted by
    /// light (what [`Self::lit_at`] holds, without building a map).
    pub fn lit_codes_at(&self, trigger: u64) -> Vec<(u32, u16)> {
        let t = self.settled();
        t.get(trigger).map(lit_codes).unwrap_or_default()
    }

    /// [`Self::lit_codes_at`] once every bus has recorded edge `trigger`
    /// (any bus, when their number is not declared); `None` before.
    pub fn lit_codes_if_latched(&self, trigger: u64) -> Option<Vec<(u32, u16)>> {
        let expected = self.expected_buses().max(1);
        let t = self.lock();
        t.get(trigger)
            .filter(|e| e.buses() >= expected)
            .map(lit_codes)
    }

    /// Controllers `(bus, address)` that had nothing to latch at `trigger`.
    pub fn underruns_at(&self, trigger: u64) -> Vec<(u16, u8)> {
        let t = self.settled();
        t.get(trigger)
            .map(|e| e.underruns.clone())
            .unwrap_or_default()
    }

    /// Edges at least one bus has recorded (of those kept).
    pub fn trigger_count(&self) -> usize {
        self.settled().by_index.len()
    }

    /// Waits until `buses` buses have recorded edge `trigger`; false on timeout.
    pub fn wait_for(&self, trigger: u64, buses: usize, timeout: Duration) -> bool {
        self.wait_edge(trigger, buses, timeout).is_some()
    }

    /// [`Self::wait_for`], then the edge's lit lights and level codes
    /// ([`Self::lit_codes_at`]) under the same lock: one acquisition per
    /// camera frame instead of two, on the lock every camera shares.
    pub fn wait_lit_codes(
        &self,
        trigger: u64,
        buses: usize,
        timeout: Duration,
    ) -> Option<Vec<(u32, u16)>> {
        let t = self.wait_edge(trigger, buses, timeout)?;
        t.get(trigger).map(lit_codes)
    }

    /// The lock, once `buses` buses have recorded edge `trigger`; `None`
    /// on timeout.
    fn wait_edge(
        &self,
        trigger: u64,
        buses: usize,
        timeout: Duration,
    ) -> Option<std::sync::MutexGuard<'_, Edges>> {
        let deadline = Instant::now() + timeout;
        let mut t = self.lock();
        if t.get(trigger).is_some_and(|e| e.buses() >= buses) {
            return Some(t);
        }
        // Counted under the lock, so a record sees it before it decides
        // whom to wake.
        let partial = buses < self.expected_buses.load(Ordering::Relaxed);
        if partial {
            self.partial_waiters.fetch_add(1, Ordering::Relaxed);
        }
        let done = loop {
            if t.get(trigger).is_some_and(|e| e.buses() >= buses) {
                break true;
            }
            let now = Instant::now();
            if now >= deadline {
                break false;
            }
            t = self
                .changed
                .wait_timeout(t, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        };
        if partial {
            self.partial_waiters.fetch_sub(1, Ordering::Relaxed);
        }
        done.then_some(t)
    }
}

/// The lit lights of one edge and their level codes, sorted by light.
fn lit_codes(edge: &Trigger) -> Vec<(u32, u16)> {
    let mut out: Vec<(u32, u16)> = Vec::new();
    for (light, level) in edge
        .channels(true)
        .iter()
        .filter_map(|c| c.light.map(|l| (l, c.level)))
    {
        // A light on two channels counts once, the later one, as in `lit_at`.
        match out.last_mut() {
            Some(last) if last.0 == light => last.1 = level,
            _ => out.push((light, level)),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(log: &LatchedLog, trigger: u64, bus: u16) {
        log.record_bus(trigger, bus, [], []);
    }

    #[test]
    fn a_waiter_for_some_buses_is_woken_by_a_partial_edge() {
        let log = LatchedLog::new();
        log.set_expected_buses(2);
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::scope(|s| {
            s.spawn(|| {
                let _ = tx.send(log.wait_for(5, 1, Duration::from_secs(120)));
            });
            // Until the waiter is registered (it counts itself under the lock).
            while log.partial_waiters.load(Ordering::Relaxed) == 0 {
                std::thread::yield_now();
            }
            // One bus of two: not a complete edge, yet it is what it waits for.
            record(&log, 5, 0);
            // Without the wake-up it would sleep its whole 120 s.
            assert_eq!(rx.recv_timeout(Duration::from_secs(60)), Ok(true));
        });
        assert_eq!(log.partial_waiters.load(Ordering::Relaxed), 0);
        record(&log, 5, 1);
        assert!(log.wait_for(5, 2, Duration::ZERO));
        assert!(!log.wait_for(6, 1, Duration::ZERO));
    }

    fn lit(light: u32, bus: u16, level: u16) -> LatchedChannel {
        LatchedChannel {
            light: Some(light),
            bus,
            address: 0,
            channel: 0,
            level,
        }
    }

    #[test]
    fn the_log_keeps_its_newest_edges_and_every_channel_of_each() {
        let log = LatchedLog::new();
        log.set_expected_buses(1);
        log.set_capacity(100);
        let channels = |t: u64| {
            (0..4u8).map(move |ch| LatchedChannel {
                light: Some(u32::from(ch)),
                bus: 0,
                address: 1,
                channel: ch,
                level: if u64::from(ch) == t % 4 { 500 } else { 0 },
            })
        };
        for t in 0..250u64 {
            log.record_bus(t, 0, channels(t), []);
        }
        assert_eq!(log.trigger_count(), 100);
        assert_eq!(log.dropped_edges(), 150);
        assert_eq!(
            log.lock().by_index.capacity(),
            101,
            "the window and one more"
        );
        assert!(log.levels_at(149).is_empty(), "dropped");
        // A kept edge still has every channel, dark ones included.
        let all = log.levels_at(249);
        assert_eq!(all, channels(249).collect::<Vec<_>>());
        assert_eq!(log.lit_codes_at(249), vec![(1, 500)]);
        // The layout is stored once: every kept edge shares it.
        let t = log.lock();
        let first = &t.get(150).expect("kept").records[0].layout;
        assert!(
            t.by_index
                .iter()
                .all(|(_, e)| Arc::ptr_eq(&e.records[0].layout, first))
        );
    }

    #[test]
    fn a_bus_and_a_dmx_universe_of_the_same_number_are_two_latchers() {
        let log = LatchedLog::new();
        log.set_expected_buses(2);
        log.record_bus(0, 1, [lit(1, 1, 10)], []);
        assert_eq!(log.lit_codes_if_latched(0), None, "one of two");
        // Universe 1 is not bus 1 recording edge 0 again (a new train).
        log.record_universe(0, 0, 1, [lit(2, 1, 20)]);
        assert_eq!(log.lit_codes_if_latched(0), Some(vec![(1, 10), (2, 20)]));
        // Universe 1 of another output is a third latcher.
        log.record_universe(1, 1, 1, [lit(3, 1, 30)]);
        log.record_universe(1, 0, 1, [lit(2, 1, 21)]);
        assert_eq!(log.lit_codes_if_latched(1), Some(vec![(2, 21), (3, 30)]));
    }

    #[test]
    fn a_new_pulse_train_replaces_the_last_takes_edges() {
        let log = LatchedLog::new();
        log.set_expected_buses(2);
        // The first take: edges 0-2 on buses 0 and 1.
        for t in 0..3u64 {
            log.record_bus(t, 0, [lit(1, 0, 100 + t as u16)], []);
            log.record_bus(t, 1, [lit(2, 1, 200)], []);
        }
        assert_eq!(log.lit_codes_if_latched(2), Some(vec![(1, 102), (2, 200)]));
        // The second take starts counting at 0 again: bus 0 first.
        log.record_bus(0, 0, [lit(1, 0, 7)], []);
        assert_eq!(
            log.lit_codes_if_latched(0),
            None,
            "bus 1 has not latched edge 0 yet"
        );
        assert_eq!(
            log.lit_codes_if_latched(2),
            None,
            "edge 2 of the last take is no longer whole"
        );
        log.record_bus(0, 1, [lit(2, 1, 9)], []);
        assert_eq!(log.lit_codes_if_latched(0), Some(vec![(1, 7), (2, 9)]));
        assert!(!log.wait_for(1, 2, Duration::ZERO));
    }
}
