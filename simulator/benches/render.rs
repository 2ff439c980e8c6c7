//! Render benchmark: Mpx/s per core with 1, 5 and 10 lights and fully lit,
//! for a static subject (cached geometry and shadows) and a moving one
//! (everything per frame), the sensor's exposure, and whether 140 cameras
//! at 90 fps fit in 2 cores at each scale. Single-threaded, medians.
//! Then the dome's render service as the cameras use it: 140 cameras at
//! CI scale under a Group-5 take, on 2 threads, after one warm-up cycle,
//! noise on and off, as a ratio to the real-time need.
//!
//! `cargo bench -p lightstage-simulator --bench render`
//! (`-- --service` runs only the service part; `-- --quick` runs CI scale
//! only, one run per figure, and the service on a 10-camera dome: a check
//! of `docs/regen-figures.sh`, not a measurement).
//!
//! Besides the tables, three machine-readable lines (`BENCH_JSON {...}`,
//! benches `render_frame`, `render_mix` and `render_service`) carry the
//! same figures for `docs/regen-figures.sh`.

use std::hint::black_box;
use std::time::Instant;

use std::collections::BTreeSet;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use lightstage_drivers::led::protocol::level_code;
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, PlanStep, SessionConfig, SimDomeSpec, TakeLength,
};
use lightstage_simulator::latched::{LatchedChannel, LatchedLog};
use lightstage_simulator::render::{
    CI_SCALE, CameraFrame, RenderConfig, RenderService, Renderer, SensorConfig, SubjectConfig,
    expose_plane_into, sensor_plane,
};

const RUNS: usize = 7;
const CAMERAS: f64 = 140.0;
const FPS: f64 = 90.0;
const CORES: f64 = 2.0;

/// `--quick`: one run per figure, CI scale only, a 10-camera dome for the
/// service.
static QUICK: AtomicBool = AtomicBool::new(false);

fn quick() -> bool {
    QUICK.load(Ordering::Relaxed)
}

/// Runs per figure.
fn runs() -> usize {
    if quick() { 1 } else { RUNS }
}

/// The machine-readable summary line `docs/regen-figures.sh` collects.
fn summary_line(bench: &str, setup: &str, figures: &[(String, f64, &str)]) -> String {
    lightstage_plot::bench::summary_line(bench, setup, figures)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds of `f` over `runs()` runs, each of `reps` calls.
fn time(reps: usize, mut f: impl FnMut(usize)) -> f64 {
    let v = (0..runs())
        .map(|_| {
            let t = Instant::now();
            for i in 0..reps {
                f(i);
            }
            t.elapsed().as_secs_f64() / reps as f64
        })
        .collect();
    median(v)
}

fn sets(dome: &DomeCalibration) -> Vec<(&'static str, Vec<(u32, f32)>)> {
    // Spread groups: lights i, i+46, ... like a stratified pattern frame.
    let pick = |k: usize| -> Vec<(u32, f32)> {
        (0..k)
            .map(|j| (dome.lights[(7 + j * 46) % dome.lights.len()].id, 1.0))
            .collect()
    };
    vec![
        ("1 light", pick(1)),
        ("5 lights", pick(5)),
        ("10 lights", pick(10)),
        (
            "fully lit",
            dome.lights.iter().map(|l| (l.id, 0.25)).collect(),
        ),
    ]
}

fn main() {
    QUICK.store(std::env::args().any(|a| a == "--quick"), Ordering::Relaxed);
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let (frame_lines, mix_line) = if std::env::args().any(|a| a == "--service") {
        (None, None)
    } else {
        let (f, m) = per_frame(&dome);
        (Some(f), Some(m))
    };
    let service_line = if quick() {
        service(&DomeCalibration::simulated(&SimDomeSpec {
            cameras: 10,
            ..SimDomeSpec::default()
        }))
    } else {
        service(&dome)
    };
    println!();
    for line in [frame_lines, mix_line, Some(service_line)]
        .into_iter()
        .flatten()
    {
        println!("{line}");
    }
}

/// Records every step of `steps` in `log` as the dome's boards would.
fn latch_plan(dome: &DomeCalibration, log: &LatchedLog, steps: &[PlanStep]) {
    let buses: BTreeSet<u16> = dome.lights.iter().map(|l| l.bus).collect();
    for (t, step) in steps.iter().enumerate() {
        let mut level = vec![0u16; dome.lights.len()];
        for (&id, &v) in step.lights.iter().zip(&step.levels) {
            if let Some(i) = dome.lights.iter().position(|l| l.id == id) {
                level[i] = level_code(v);
            }
        }
        for &bus in &buses {
            let channels = dome
                .lights
                .iter()
                .enumerate()
                .filter(|(_, l)| l.bus == bus)
                .map(|(i, l)| LatchedChannel {
                    light: Some(l.id),
                    bus,
                    address: l.address as u8,
                    channel: l.channel as u8,
                    level: level[i],
                });
            log.record_bus(t as u64, bus, channels, []);
        }
    }
}

/// CPU time this thread has run, from the scheduler (ns): on a machine
/// shared with other jobs wall time measures the load, this the work.
fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// Wall seconds and summed CPU seconds to form every camera's frame for
/// `triggers`, the cameras split over `threads` threads (camera k on
/// thread k mod threads).
fn run_service(
    service: &RenderService,
    dome: &DomeCalibration,
    triggers: std::ops::Range<u64>,
    threads: usize,
) -> (f64, f64) {
    let t = Instant::now();
    let cpu_ns: u64 = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|k| {
                let triggers = triggers.clone();
                scope.spawn(move || {
                    let cpu0 = thread_cpu_ns();
                    let cams: Vec<u32> = dome
                        .cameras
                        .iter()
                        .skip(k)
                        .step_by(threads)
                        .map(|c| c.id)
                        .collect();
                    let frames: Vec<CameraFrame> = cams
                        .iter()
                        .map(|&id| {
                            let (width, height) = service.size(id).expect("camera");
                            CameraFrame {
                                trigger: 0,
                                device_time_ns: 0,
                                width,
                                height,
                                pixel_format: service.pixel_format(id).expect("camera"),
                                exposure_us: 2500.0,
                                gain_db: 0.0,
                            }
                        })
                        .collect();
                    for trigger in triggers {
                        for (&id, f) in cams.iter().zip(&frames) {
                            let f = CameraFrame {
                                trigger,
                                device_time_ns: trigger * 11_111_111,
                                ..*f
                            };
                            black_box(service.capture(id, &f).expect("frame"));
                        }
                    }
                    thread_cpu_ns() - cpu0
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("bench thread"))
            .sum()
    });
    (t.elapsed().as_secs_f64(), cpu_ns as f64 * 1e-9)
}

/// The render service as a rendered dome uses it; returns its summary line.
fn service(dome: &DomeCalibration) -> String {
    let mut figures: Vec<(String, f64, &str)> = Vec::new();
    let threads = CORES as usize;
    let mut config = SessionConfig::new(
        PatternSpec::new(PatternKind::Group, 5),
        TakeLength::Frames(1000),
    );
    config.photosensitivity_acknowledged = true;
    let plan = Plan::new(dome, &config).expect("plan");
    let cycle = plan.cycle_frames();
    let steps: Vec<PlanStep> = plan.steps().take(2 * cycle as usize).collect();
    let log = LatchedLog::new();
    latch_plan(dome, &log, &steps);
    let cameras = dome.cameras.len() as f64;
    let need = cameras * FPS;
    // The sensor model alone, one thread, on a Group-5 frame's plane.
    let r = Renderer::new(dome, SubjectConfig::static_neutral(), CI_SCALE).expect("renderer");
    let cam = dome.cameras[70 % dome.cameras.len()].id;
    let lit: Vec<(u32, f32)> = steps[1]
        .lights
        .iter()
        .copied()
        .zip(steps[1].levels.iter().copied())
        .collect();
    let img = r.render_linear(cam, &lit, 0).expect("render");
    let plane = sensor_plane(&img, lightstage_schemas::PixelFormat::BayerRG8);
    let mut out = vec![0u8; plane.len()];
    for noise in [true, false] {
        let sensor = SensorConfig {
            noise,
            ..SensorConfig::default()
        };
        // Enough reps for the scheduler's CPU clock to advance (it may not
        // tick per microsecond).
        let reps = 2000;
        let runs: Vec<f64> = (0..runs())
            .map(|_| {
                let c0 = thread_cpu_ns();
                for i in 0..reps {
                    let cfg = SensorConfig {
                        seed: i as u64,
                        ..sensor
                    };
                    expose_plane_into(&plane, &cfg, &mut out).expect("expose");
                    black_box(&out);
                }
                (thread_cpu_ns() - c0) as f64 * 1e-9 / reps as f64
            })
            .collect();
        let s = median(runs);
        let on = if noise { "on" } else { "off" };
        figures.push((
            format!("sensor model alone, noise {on}"),
            s * 1e6,
            "us CPU/frame",
        ));
        figures.push((
            format!("sensor model alone, noise {on}, per CPU-second"),
            plane.len() as f64 / s / 1e6,
            "Mpx/s",
        ));
        println!(
            "sensor model, noise {}: {:.1} us CPU per {}-pixel frame, {:.0} Mpx/s per CPU-second",
            if noise { "on" } else { "off" },
            s * 1e6,
            plane.len(),
            plane.len() as f64 / s / 1e6
        );
    }
    println!();
    println!(
        "Render service: {} cameras at CI scale, Group-5 ({cycle} frames a cycle), \
         {threads} threads, medians of {} cycles after one warm-up cycle.",
        dome.cameras.len(),
        runs()
    );
    println!();
    println!(
        "Wall time counts the machine's load; CPU time (the threads' scheduler time) the work, \
         so 'on {threads} cores' = {threads} / CPU seconds per camera-frame."
    );
    println!();
    println!(
        "| noise | warm-up cycle, wall (s) | camera-frames/s, wall | us CPU/camera-frame | camera-frames/s on {threads} cores | real time ({need:.0}/s) on {threads} cores? | cache hits | cache MB |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for noise in [true, false] {
        let config = RenderConfig {
            sensor: SensorConfig {
                noise,
                ..SensorConfig::default()
            },
            latch_timeout_ms: 0,
            ..RenderConfig::default()
        };
        let service = RenderService::new(dome, Arc::clone(&log), config).expect("service");
        let (warm, _) = run_service(&service, dome, 0..cycle, threads);
        let runs: Vec<(f64, f64)> = (0..runs())
            .map(|_| run_service(&service, dome, cycle..2 * cycle, threads))
            .collect();
        let frames = cameras * cycle as f64;
        let wall = median(runs.iter().map(|r| r.0).collect());
        let cpu = median(runs.iter().map(|r| r.1).collect());
        let rate = threads as f64 * frames / cpu;
        let stats = service.stats();
        let hits = stats.cache_hits as f64 / (stats.cache_hits + stats.cache_misses).max(1) as f64;
        let on = if noise { "on" } else { "off" };
        figures.extend([
            (format!("noise {on}: warm-up cycle, wall"), warm, "s"),
            (
                format!("noise {on}: camera-frames/s, wall"),
                frames / wall,
                "1/s",
            ),
            (
                format!("noise {on}: CPU per camera-frame"),
                cpu / frames * 1e6,
                "us",
            ),
            (
                format!("noise {on}: camera-frames/s on {threads} cores (CPU time)"),
                rate,
                "1/s",
            ),
            (
                format!("noise {on}: real time on {threads} cores (> 1: yes)"),
                rate / need,
                "x",
            ),
            (format!("noise {on}: cache hits"), hits * 100.0, "%"),
            (
                format!("noise {on}: cache"),
                stats.cache_bytes as f64 / 1e6,
                "MB",
            ),
        ]);
        println!(
            "| {} | {warm:.2} | {:.0} | {:.1} | {rate:.0} | {} ({:.2}x) | {:.3} | {:.0} |",
            if noise { "on" } else { "off" },
            frames / wall,
            cpu / frames * 1e6,
            if rate >= need { "yes" } else { "no" },
            rate / need,
            hits,
            stats.cache_bytes as f64 / 1e6
        );
    }
    summary_line(
        "render_service",
        &format!(
            "{} cameras at CI scale, Group-5 ({cycle} frames a cycle), {threads} threads, \
             medians of {} cycles after one warm-up cycle; real-time need {need:.0} camera-frames/s",
            dome.cameras.len(),
            runs()
        ),
        &figures,
    )
}

/// Per-frame render costs; returns the `render_frame` and `render_mix`
/// summary lines.
fn per_frame(dome: &DomeCalibration) -> (String, String) {
    let dome = dome.clone();
    let cam = 70;
    let sets = sets(&dome);
    let mut frame_figures: Vec<(String, f64, &str)> = Vec::new();
    let mut mix_figures: Vec<(String, f64, &str)> = Vec::new();
    println!("render benchmark, one core, medians of {} runs", runs());
    println!();
    println!("| scale | size | subject | lights | ms/frame | Mpx/s/core |");
    println!("|---|---|---|---|---|---|");
    let mut mix = Vec::new();
    let scales: &[(&str, f64)] = if quick() {
        &[("1/64 (CI)", CI_SCALE)]
    } else {
        &[
            ("1/16", 1.0 / 16.0),
            ("1/32", 1.0 / 32.0),
            ("1/64 (CI)", CI_SCALE),
        ]
    };
    for &(name, scale) in scales {
        for (subject_name, subject) in [
            ("static", SubjectConfig::static_neutral()),
            ("moving", SubjectConfig::moving()),
        ] {
            if subject.is_static() {
                // Cold start: geometry and all 460 lights' visibility, once.
                let t = Instant::now();
                let fresh = Renderer::new(&dome, subject, scale).expect("renderer");
                black_box(fresh.render_linear(cam, &sets[3].1, 0).expect("render"));
                let cold_ms = t.elapsed().as_secs_f64() * 1e3;
                frame_figures.push((
                    format!("{name} static, first fully-lit frame (cold caches)"),
                    cold_ms,
                    "ms",
                ));
                println!(
                    "| {name} | | static | first fully-lit frame (cold caches) | {cold_ms:.1} | |"
                );
            }
            let r = Renderer::new(&dome, subject, scale).expect("renderer");
            let (w, h) = r.size(cam).expect("camera");
            let px = f64::from(w * h);
            let mut per_set = Vec::new();
            for (set_name, lights) in &sets {
                // Warm the static caches (geometry, visibility, memo).
                black_box(r.render_linear(cam, lights, 0).expect("render"));
                let reps = if quick() {
                    2
                } else if subject.is_static() || lights.len() < 50 {
                    20
                } else {
                    2
                };
                let s = time(reps, |i| {
                    // A new time per frame: the moving subject re-poses.
                    let t = 11_111_111 * (i as u64 + 1);
                    black_box(r.render_linear(cam, lights, t).expect("render"));
                });
                per_set.push(s);
                frame_figures.push((
                    format!("{name} {w}x{h} {subject_name}, {set_name}"),
                    s * 1e3,
                    "ms",
                ));
                frame_figures.push((
                    format!("{name} {w}x{h} {subject_name}, {set_name}, per core"),
                    px / s / 1e6,
                    "Mpx/s",
                ));
                println!(
                    "| {name} | {w}x{h} | {subject_name} | {set_name} | {:.3} | {:.1} |",
                    s * 1e3,
                    px / s / 1e6
                );
            }
            let expose_s = {
                let img = r.render_linear(cam, &sets[1].1, 0).expect("render");
                let sensor = SensorConfig::default();
                time(if quick() { 2 } else { 20 }, |i| {
                    let s = SensorConfig {
                        seed: i as u64,
                        ..sensor
                    };
                    black_box(r.expose(cam, &img, &s).expect("expose"));
                })
            };
            frame_figures.push((
                format!("{name} {w}x{h} {subject_name}, expose (noise, mosaic)"),
                expose_s * 1e3,
                "ms",
            ));
            frame_figures.push((
                format!("{name} {w}x{h} {subject_name}, expose (noise, mosaic), per core"),
                px / expose_s / 1e6,
                "Mpx/s",
            ));
            println!(
                "| {name} | {w}x{h} | {subject_name} | expose (noise, mosaic) | {:.3} | {:.1} |",
                expose_s * 1e3,
                px / expose_s / 1e6
            );
            // The take's mix: a fully-lit frame, then two pattern frames
            // (Group-5, or Group-10 the worst), each exposed.
            let g5 = (per_set[3] + 2.0 * per_set[1]) / 3.0 + expose_s;
            let g10 = (per_set[3] + 2.0 * per_set[2]) / 3.0 + expose_s;
            mix.push((name, w, h, subject_name, g5, g10));
        }
    }
    println!();
    println!(
        "Real time: {CAMERAS} cameras x {FPS} fps = {} camera-frames/s on {CORES} cores;",
        CAMERAS * FPS
    );
    println!("frame mix = (fully lit + 2 pattern frames) / 3, plus exposure.");
    println!();
    println!(
        "| scale | size | subject | ms/camera-frame, Group-5 mix | Group-10 mix | camera-frames/s on {CORES} cores (Group-10) | real time? |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, w, h, subject, g5, g10) in mix {
        let rate = CORES / g10;
        let need = CAMERAS * FPS;
        mix_figures.extend([
            (
                format!("{name} {w}x{h} {subject}, Group-5 mix"),
                g5 * 1e3,
                "ms/camera-frame",
            ),
            (
                format!("{name} {w}x{h} {subject}, Group-10 mix"),
                g10 * 1e3,
                "ms/camera-frame",
            ),
            (
                format!(
                    "{name} {w}x{h} {subject}, real time on {CORES} cores, Group-10 (> 1: yes)"
                ),
                rate / need,
                "x",
            ),
            (
                format!("{name} {w}x{h} {subject}, real time on {CORES} cores, Group-5 (> 1: yes)"),
                CORES / g5 / need,
                "x",
            ),
        ]);
        println!(
            "| {name} | {w}x{h} | {subject} | {:.3} | {:.3} | {:.0} | {} ({:.2}x; Group-5 {:.2}x) |",
            g5 * 1e3,
            g10 * 1e3,
            rate,
            if rate >= CAMERAS * FPS { "yes" } else { "no" },
            rate / (CAMERAS * FPS),
            CORES / g5 / (CAMERAS * FPS)
        );
    }
    let setup = format!(
        "one thread, camera {cam}, medians of {} runs, caches warm unless stated; real time = \
         {CAMERAS} cameras x {FPS} fps on {CORES} cores, frame mix (fully lit + 2 pattern frames) / 3 plus exposure",
        runs()
    );
    (
        summary_line("render_frame", &setup, &frame_figures),
        summary_line("render_mix", &setup, &mix_figures),
    )
}
