//! Issue 29's leak check, in a process of its own so that no other test
//! opens or closes descriptors meanwhile: 100 unplug and replug cycles of
//! an LED bus and the sync generator through the production drivers.

mod device_support;

use device_support::*;

/// Open file descriptors and resident memory (kB) of this process.
fn fds_and_rss_kb() -> (usize, u64) {
    let fds = std::fs::read_dir("/proc/self/fd").unwrap().count();
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap();
    (fds, rss)
}

/// 100 unplug and replug cycles of an LED bus (its board's pty closed,
/// a new one made behind the same link) and of the sync generator (its
/// cable pulled): each is `missing` after the pull and `present` after
/// the replug, and the process ends them holding the descriptors and
/// memory it held after the first.
#[test]
fn a_hundred_unplug_and_replug_cycles_leak_no_descriptor_or_memory() {
    use lightstage_schemas::DeviceState;
    let dir = tempfile::tempdir().unwrap();
    let (mut sim, mut linked) = linked_rig(dir.path());
    let mut simulated = lightstage_capture::rig::Rig::open_sim(
        &small_dome(),
        lightstage_simulator::render::CI_SCALE,
        BAUD,
    )
    .unwrap();
    let sync = simulated.sim().unwrap().lock().unwrap().sync.clone();
    let bus_key = [("led_bus".to_string(), 0)];
    let sync_key = [("sync".to_string(), 0)];
    let mut cycle = |n: usize| {
        // The LED bus: its cable pulled, then a new pty behind the link.
        sim.leds.boards[0].unplug();
        remove_link(dir.path(), 0);
        let found = linked.bus_health();
        assert_eq!(
            health_of(&found, "led_bus", 0).state,
            DeviceState::Missing,
            "cycle {n}"
        );
        let pty = sim.leds.replug(0).unwrap();
        point_link(dir.path(), 0, &pty);
        let found = linked.reconnect(&bus_key);
        assert!(health_of(&found, "led_bus", 0).ok, "cycle {n}: {found:?}");
        // The sync generator: its cable pulled and plugged back.
        sync.unplug();
        let found = simulated.bus_health();
        assert_eq!(
            health_of(&found, "sync", 0).state,
            DeviceState::Missing,
            "cycle {n}"
        );
        sync.replug();
        let found = simulated.reconnect(&sync_key);
        assert!(health_of(&found, "sync", 0).ok, "cycle {n}: {found:?}");
    };
    cycle(1);
    let first = fds_and_rss_kb();
    for n in 2..=100 {
        cycle(n);
    }
    let last = fds_and_rss_kb();
    eprintln!(
        "figure: after cycle 1: {} fds, {} kB RSS; after cycle 100: {} fds, {} kB RSS",
        first.0, first.1, last.0, last.1
    );
    assert_eq!(
        last.0, first.0,
        "descriptors after 100 cycles against the first"
    );
    assert!(
        last.1 < first.1 + 4 * 1024,
        "RSS grew from {} kB to {} kB",
        first.1,
        last.1
    );
}
