//! How far apart consecutive pattern frames are, against the best any fixed
//! cyclic order of the strata could do. Regenerates the spread table of
//! `docs/patterns.md`:
//! `cargo run --release -p lightstage-patterns --example spread [SECONDS]`
//!
//! The ratio is the plan's `consecutive_spread_ratio`: the mean angle between
//! the light centroids of consecutive pattern frames over the mean angle
//! between two pattern frames drawn at random. The best cyclic order is found
//! by trying every cyclic order of the strata; its ratio is the expected one
//! for a schedule that visits the strata in that order and draws each member
//! at random.
use lightstage_patterns::Plan;
use lightstage_schemas::{
    DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, StepKind, TakeLength,
};

type Vec3 = [f64; 3];

fn angle(a: Vec3, b: Vec3) -> f64 {
    let cross = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    cross.iter().map(|c| c * c).sum::<f64>().sqrt().atan2(dot)
}

fn centroid(dirs: &[Vec3], lights: &[usize]) -> Vec3 {
    let s = lights.iter().fold([0.0; 3], |acc, &i| {
        [
            acc[0] + dirs[i][0],
            acc[1] + dirs[i][1],
            acc[2] + dirs[i][2],
        ]
    });
    let n = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
    [s[0] / n, s[1] / n, s[2] / n]
}

/// Member centroids of each stratum, from the plan's fixed pattern table.
fn member_centroids(plan: &Plan) -> Vec<Vec<Vec3>> {
    let dirs = plan.light_directions();
    let index_of = |id: u32| {
        plan.light_ids()
            .binary_search(&id)
            .expect("a session light")
    };
    let mut strata: Vec<Vec<Vec3>> = vec![Vec::new(); plan.strata().len()];
    for entry in plan
        .pattern_table()
        .iter()
        .filter(|e| e.kind == StepKind::Pattern)
    {
        let lights: Vec<usize> = entry.lights.iter().map(|&id| index_of(id)).collect();
        let s = entry.stratum.expect("a pattern's stratum") as usize;
        strata[s].push(centroid(dirs, &lights));
    }
    strata
}

/// Every cyclic order of `0..n` that starts at 0, by Heap's algorithm on the rest.
fn cyclic_orders(n: usize, mut visit: impl FnMut(&[usize])) {
    let mut order: Vec<usize> = (0..n).collect();
    let mut c = vec![0; n];
    visit(&order);
    let mut i = 1;
    while i < n - 1 {
        if c[i] < i {
            let j = if i % 2 == 0 { 0 } else { c[i] };
            order.swap(1 + j, 1 + i);
            visit(&order);
            c[i] += 1;
            i = 1;
        } else {
            c[i] = 0;
            i += 1;
        }
    }
}

/// The best cyclic order of the strata and its mean consecutive angle, radians.
fn best_cyclic_order(strata: &[Vec<Vec3>]) -> (Vec<usize>, f64) {
    let n = strata.len();
    let mut mean = vec![0.0; n * n];
    for a in 0..n {
        for b in 0..n {
            let sum: f64 = strata[a]
                .iter()
                .flat_map(|&x| strata[b].iter().map(move |&y| angle(x, y)))
                .sum();
            mean[a * n + b] = sum / (strata[a].len() * strata[b].len()) as f64;
        }
    }
    let mut best = (Vec::new(), f64::NEG_INFINITY);
    cyclic_orders(n, |order| {
        let total: f64 = (0..n)
            .map(|i| mean[order[i] * n + order[(i + 1) % n]])
            .sum();
        if total / n as f64 > best.1 {
            best = (order.to_vec(), total / n as f64);
        }
    });
    best
}

fn main() {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(3600.0);
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    println!("default dome, 90 fps, every third frame fully lit, {seconds} s, seed 0");
    println!(
        "| pattern | consecutive | random pair | ratio | best cyclic order of the strata | its ratio |"
    );
    println!("|---|---|---|---|---|---|");
    for (name, kind, k) in [
        ("olat", PatternKind::Olat, 1),
        ("group5", PatternKind::Group, 5),
        ("group10", PatternKind::Group, 10),
        ("random5", PatternKind::Random, 5),
    ] {
        let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Seconds(seconds));
        cfg.photosensitivity_acknowledged = true;
        let plan = Plan::new(&dome, &cfg).expect("a valid plan");
        let s = plan.summarize().expect("within the limits");
        let (order, ratio) = if kind == PatternKind::Random {
            // Random's sets are new every cycle: no fixed members to order.
            ("-".to_string(), "-".to_string())
        } else {
            let (order, mean_rad) = best_cyclic_order(&member_centroids(&plan));
            let order: Vec<String> = order.iter().map(usize::to_string).collect();
            let ratio = mean_rad.to_degrees() / s.mean_random_pair_angle_deg;
            (order.join(" "), format!("{ratio:.3}"))
        };
        println!(
            "| {name} | {:.1}° | {:.1}° | {:.3} | {order} | {ratio} |",
            s.mean_consecutive_angle_deg, s.mean_random_pair_angle_deg, s.consecutive_spread_ratio
        );
    }
}
