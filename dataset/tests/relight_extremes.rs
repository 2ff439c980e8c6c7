//! Stiff and extreme inputs to relighting (issue 7): each has a typed error
//! or a defined, finite result.

use lightstage_dataset::align::{apply, colour_alignment};
use lightstage_dataset::envmap::{EnvMap, EnvMapError, Sanitize};
use lightstage_dataset::relight::{OlatBasis, OlatLight, RelightError};

const RADIUS_MM: f64 = 1100.0;

/// `n` lights spread over the sphere (a Fibonacci lattice), each image a
/// distinct pattern so that sums are checkable.
fn basis(n: usize, width: usize, height: usize, grey: bool) -> OlatBasis {
    let mut b = OlatBasis::new(width, height).unwrap();
    for j in 0..n {
        let y = 1.0 - 2.0 * (j as f64 + 0.5) / n as f64;
        let r = (1.0 - y * y).sqrt();
        let phi = j as f64 * 2.399_963;
        let img = (0..width * height * 3)
            .map(|i| {
                let channel = if grey { 0 } else { i % 3 };
                0.01 + ((i / 3 * 31 + j * 7 + channel * 5) % 23) as f32 * 0.05
            })
            .collect();
        b.push(
            OlatLight {
                id: j as u32,
                position_mm: [
                    RADIUS_MM * r * phi.sin(),
                    RADIUS_MM * y,
                    RADIUS_MM * r * phi.cos(),
                ],
                rgb_gain: [1.0; 3],
            },
            img,
        )
        .unwrap();
    }
    b
}

fn map(width: usize, height: usize, f: impl Fn(usize, usize) -> [f32; 3]) -> EnvMap {
    EnvMap {
        width,
        height,
        texels: (0..width * height)
            .map(|i| f(i % width, i / width))
            .collect(),
    }
}

#[test]
fn an_all_black_map_relights_to_a_black_image_reading_no_light() {
    let b = basis(40, 6, 4, false);
    let black = map(32, 16, |_, _| [0.0; 3]);
    let w = b.envmap_weights(&black, 2).unwrap();
    assert!(w.iter().flatten().all(|v| *v == 0.0));
    let r = b.relight(&w).unwrap();
    assert_eq!(r.lights_used, 0);
    assert!(r.rgb.iter().all(|v| *v == 0.0), "black, never NaN");
    // Normalizing it is the one thing with no defined result.
    assert!(black.normalized(8.0).is_err());
}

#[test]
fn nan_and_inf_texels_are_refused_until_sanitized() {
    let b = basis(40, 6, 4, false);
    let mut m = map(32, 16, |_, _| [1.0; 3]);
    m.texels[17] = [f32::NAN, 1.0, 1.0];
    m.texels[100] = [1.0, f32::INFINITY, 1.0];
    m.texels[200] = [1.0, 1.0, f32::NEG_INFINITY];
    match b.envmap_weights(&m, 1) {
        Err(RelightError::EnvMap(EnvMapError::BadTexels { count: 3, .. })) => {}
        other => panic!("{other:?}"),
    }
    let mut zeroed = m.clone();
    assert_eq!(zeroed.sanitize(Sanitize::Zero), 3);
    let r = b.relight(&b.envmap_weights(&zeroed, 1).unwrap()).unwrap();
    assert!(r.rgb.iter().all(|v| v.is_finite() && *v > 0.0));
    // Clamping +inf to f32::MAX gives a legal map; the relit green channel
    // is huge but finite (an overflow would be RelightError::Overflow).
    let mut clamped = m;
    clamped.sanitize(Sanitize::Clamp);
    let r = b.relight(&b.envmap_weights(&clamped, 1).unwrap()).unwrap();
    assert!(r.rgb.iter().all(|v| v.is_finite()));
    assert!(r.rgb.iter().skip(1).step_by(3).all(|g| *g > 1e30));
}

#[test]
fn a_relit_image_past_f32_is_a_typed_overflow_not_an_infinity() {
    let b = basis(4, 2, 2, false);
    let w = [[f32::MAX / 2.0; 3]; 4];
    assert!(matches!(b.relight(&w), Err(RelightError::Overflow { .. })));
}

#[test]
fn a_sun_a_million_times_the_sky_keeps_its_energy_and_stays_finite() {
    let b = basis(60, 6, 4, false);
    let sky = 2.0f32;
    let sun = map(256, 128, |c, r| {
        if (c, r) == (150, 30) {
            [sky * 1.0e6; 3]
        } else {
            [sky; 3]
        }
    });
    let w = b.envmap_weights(&sun, 2).unwrap();
    let e = sun.energy();
    for (k, ek) in e.iter().enumerate() {
        let total: f64 = w.iter().map(|x| f64::from(x[k])).sum();
        assert!(
            (total - ek).abs() <= 1e-5 * ek,
            "channel {k}: weights {total} vs energy {ek}"
        );
    }
    let r = b.relight(&w).unwrap();
    // The relit image is the weighted sum (checked in f64) and finite.
    for (i, got) in r.rgb.iter().enumerate() {
        let want: f64 = (0..b.len())
            .map(|j| f64::from(w[j][i % 3]) * f64::from(b.image(j).unwrap()[i]))
            .sum();
        let got = f64::from(*got);
        assert!(got.is_finite());
        assert!(
            (got - want).abs() <= 1e-5 * want,
            "sample {i}: {got} vs {want}"
        );
    }
}

#[test]
fn a_light_at_a_tenth_of_a_millimetre_is_clamped_to_the_near_field_minimum() {
    let b = basis(40, 6, 4, false);
    let mut w = vec![[0.0f32; 3]; b.len()];
    b.add_near_field(&mut w, &[([0.1, 0.0, 0.0], [1.0, 2.0, 0.0])], RADIUS_MM)
        .unwrap();
    let lit: Vec<usize> = (0..b.len()).filter(|&j| w[j] != [0.0; 3]).collect();
    assert_eq!(lit.len(), 1, "one light takes it");
    // (1100 / 50)^2 = 484, not (1100 / 0.1)^2.
    let j = lit[0];
    assert!((w[j][0] - 484.0).abs() < 1e-3 && (w[j][1] - 968.0).abs() < 1e-3);
    assert_eq!(w[j][2], 0.0);
    // It went to the light nearest +x.
    let p = b.lights()[j].position_mm;
    assert!(
        b.lights()
            .iter()
            .all(|l| l.position_mm[0] / RADIUS_MM <= p[0] / RADIUS_MM + 1e-12)
    );
    let r = b.relight(&w).unwrap();
    assert!(r.rgb.iter().all(|v| v.is_finite()));
    assert!(matches!(
        b.add_near_field(&mut w, &[([0.1, 0.0, 0.0], [1.0; 3])], 0.0),
        Err(RelightError::DomeRadius(_))
    ));
}

#[test]
fn grey_and_constant_relit_images_align_without_nan() {
    let grey = basis(30, 8, 8, true);
    let coloured = basis(30, 8, 8, false);
    let sky = map(32, 16, |c, r| {
        [1.0 + c as f32 * 0.1, 0.5, 1.0 + r as f32 * 0.2]
    });
    let pixels = |b: &OlatBasis| -> Vec<[f32; 3]> {
        let r = b.relight(&b.envmap_weights(&sky, 1).unwrap()).unwrap();
        r.rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
    };
    let truth = pixels(&coloured);
    // A grey prediction (each pixel R = G = B up to the weights' colour):
    // use the plain grey basis lit by a white map, rank 1.
    let white = map(32, 16, |_, _| [1.0; 3]);
    let predicted: Vec<[f32; 3]> = {
        let r = grey
            .relight(&grey.envmap_weights(&white, 1).unwrap())
            .unwrap();
        r.rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
    };
    assert!(predicted.iter().all(|p| p[0] == p[1] && p[1] == p[2]));
    let q = colour_alignment(&predicted, &truth, None).unwrap();
    assert!(q.iter().flatten().all(|v| v.is_finite()), "{q:?}");
    let mut aligned = predicted.clone();
    apply(&q, &mut aligned);
    assert!(aligned.iter().flatten().all(|v| v.is_finite()));
    // Aligning can only help: the fitted grey axis beats the raw prediction.
    let err = |a: &[[f32; 3]]| -> f64 {
        a.iter()
            .zip(&truth)
            .flat_map(|(p, t)| (0..3).map(move |k| f64::from(p[k] - t[k]).powi(2)))
            .sum()
    };
    assert!(err(&aligned) <= err(&predicted));
    // A constant prediction too.
    let constant = vec![[0.7f32; 3]; truth.len()];
    let q = colour_alignment(&constant, &truth, None).unwrap();
    assert!(q.iter().flatten().all(|v| v.is_finite()), "{q:?}");
}
