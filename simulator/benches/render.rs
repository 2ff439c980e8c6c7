//! Render benchmark: Mpx/s per core with 1, 5 and 10 lights and fully lit,
//! for a static subject (cached geometry and shadows) and a moving one
//! (everything per frame), the sensor's exposure, and whether 140 cameras
//! at 90 fps fit in 2 cores at each scale. Single-threaded, medians.
//!
//! `cargo bench -p lightstage-simulator --bench render`

use std::hint::black_box;
use std::time::Instant;

use lightstage_schemas::{DomeCalibration, SimDomeSpec};
use lightstage_simulator::render::{CI_SCALE, Renderer, SensorConfig, SubjectConfig};

const RUNS: usize = 7;
const CAMERAS: f64 = 140.0;
const FPS: f64 = 90.0;
const CORES: f64 = 2.0;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds of `f` over `RUNS` runs, each of `reps` calls.
fn time(reps: usize, mut f: impl FnMut(usize)) -> f64 {
    let v = (0..RUNS)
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
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    let cam = 70;
    let sets = sets(&dome);
    println!("render benchmark, one core, medians of {RUNS} runs");
    println!();
    println!("| scale | size | subject | lights | ms/frame | Mpx/s/core |");
    println!("|---|---|---|---|---|---|");
    let mut mix = Vec::new();
    for (name, scale) in [
        ("1/16", 1.0 / 16.0),
        ("1/32", 1.0 / 32.0),
        ("1/64 (CI)", CI_SCALE),
    ] {
        for (subject_name, subject) in [
            ("static", SubjectConfig::static_neutral()),
            ("moving", SubjectConfig::moving()),
        ] {
            if subject.is_static() {
                // Cold start: geometry and all 460 lights' visibility, once.
                let t = Instant::now();
                let fresh = Renderer::new(&dome, subject, scale).expect("renderer");
                black_box(fresh.render_linear(cam, &sets[3].1, 0).expect("render"));
                println!(
                    "| {name} | | static | first fully-lit frame (cold caches) | {:.1} | |",
                    t.elapsed().as_secs_f64() * 1e3
                );
            }
            let r = Renderer::new(&dome, subject, scale).expect("renderer");
            let (w, h) = r.size(cam).expect("camera");
            let px = f64::from(w * h);
            let mut per_set = Vec::new();
            for (set_name, lights) in &sets {
                // Warm the static caches (geometry, visibility, memo).
                black_box(r.render_linear(cam, lights, 0).expect("render"));
                let reps = if subject.is_static() || lights.len() < 50 {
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
                println!(
                    "| {name} | {w}x{h} | {subject_name} | {set_name} | {:.3} | {:.1} |",
                    s * 1e3,
                    px / s / 1e6
                );
            }
            let expose_s = {
                let img = r.render_linear(cam, &sets[1].1, 0).expect("render");
                let sensor = SensorConfig::default();
                time(20, |i| {
                    let s = SensorConfig {
                        seed: i as u64,
                        ..sensor
                    };
                    black_box(r.expose(cam, &img, &s).expect("expose"));
                })
            };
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
}
