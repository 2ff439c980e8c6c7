//! Relight throughput against a memory-bandwidth baseline, in one run.
//!
//! `cargo bench -p lightstage-dataset --bench relight [-- LIGHTS WIDTH HEIGHT RUNS]`
//!
//! Both loops read the same `LIGHTS` images of `WIDTH x HEIGHT` interleaved
//! RGB f32 (default 64 images of 512 x 384, 151 MB, far past the caches)
//! and write one output: the baseline is a plain sum (`out += img`, the
//! least work that touches every byte), the relight is the library's
//! per-channel weighted sum. The ratio `baseline time / relight time` is
//! the fraction of memory bandwidth the relight reaches (target >= 0.5).
//! Medians of `RUNS` (default 15) alternating runs, one thread.

use std::hint::black_box;
use std::time::Instant;

use lightstage_dataset::relight::{OlatBasis, OlatLight, plain_sum};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The machine-readable summary line `docs/regen-figures.sh` collects.
fn summary_line(setup: &str, figures: &[(&str, f64, &str)]) -> String {
    lightstage_plot::bench::summary_line("relight", setup, figures)
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    // `--quick`: a short run for checking the regeneration script.
    let quick = std::env::args().any(|a| a == "--quick");
    let get = |i: usize, d: usize| args.get(i).copied().unwrap_or(d);
    let (lights, width, height, runs) = if quick {
        (get(0, 8), get(1, 128), get(2, 96), get(3, 3))
    } else {
        (get(0, 64), get(1, 512), get(2, 384), get(3, 15))
    };
    let mut basis = OlatBasis::new(width, height).expect("size");
    for j in 0..lights {
        let img = (0..width * height * 3)
            .map(|i| ((i + j * 31) % 97) as f32 / 97.0)
            .collect();
        let light = OlatLight {
            id: j as u32,
            position_mm: [0.0, 0.0, 1100.0],
            rgb_gain: [1.0; 3],
        };
        basis.push(light, img).expect("image");
    }
    let images: Vec<&[f32]> = (0..lights).map(|j| basis.image(j).expect("j")).collect();
    let weights: Vec<[f32; 3]> = (0..lights)
        .map(|j| [0.5 + j as f32 * 0.01, 0.4, 0.3])
        .collect();
    let mut out = vec![0.0f32; basis.samples()];
    let bytes = (lights * basis.samples() * 4) as f64;
    // Warm up both (page faults on first touch of the output).
    plain_sum(&images, &mut out);
    basis.relight_into(&weights, &mut out, 1).expect("relight");
    let (mut base, mut relit) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        let t = Instant::now();
        plain_sum(&images, black_box(&mut out));
        base.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        basis
            .relight_into(black_box(&weights), black_box(&mut out), 1)
            .expect("relight");
        relit.push(t.elapsed().as_secs_f64());
    }
    let (b, r) = (median(base), median(relit));
    println!(
        "relight bench: {lights} lights of {width}x{height} RGB f32 ({:.0} MB), {runs} runs, 1 thread",
        bytes / 1e6
    );
    println!(
        "plain sum (bandwidth baseline): median {:.2} ms, {:.2} GB/s",
        b * 1e3,
        bytes / b / 1e9
    );
    println!(
        "relight (weighted sum):         median {:.2} ms, {:.2} GB/s",
        r * 1e3,
        bytes / r / 1e9
    );
    println!(
        "ratio relight/baseline throughput: {:.2} (target >= 0.5)",
        b / r
    );
    println!(
        "{}",
        summary_line(
            &format!(
                "{lights} lights of {width}x{height} RGB f32 ({:.0} MB), {runs} runs, 1 thread",
                bytes / 1e6
            ),
            &[
                ("plain sum (bandwidth baseline)", b * 1e3, "ms"),
                ("plain sum throughput", bytes / b / 1e9, "GB/s"),
                ("relight (weighted sum)", r * 1e3, "ms"),
                ("relight throughput", bytes / r / 1e9, "GB/s"),
                (
                    "ratio relight / baseline throughput",
                    b / r,
                    "(target >= 0.5)"
                ),
            ],
        )
    );
}
