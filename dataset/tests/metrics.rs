//! SSIM and MSE against scikit-image's values on committed fixtures
//! (`tests/data/ssim/make_fixtures.py` made them; its provenance line is in
//! the file).

use lightstage_dataset::metrics::{ImageRef, MetricError, mse, ssim};

#[derive(serde::Deserialize)]
struct Case {
    name: String,
    data_range: f64,
    ssim: f64,
    mse: f64,
    b: Vec<f32>,
}

#[derive(serde::Deserialize)]
struct Fixtures {
    provenance: String,
    width: usize,
    height: usize,
    channels: usize,
    a: Vec<f32>,
    cases: Vec<Case>,
}

fn fixtures() -> Fixtures {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ssim/fixtures.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn ssim_and_mse_match_scikit_image() {
    let f = fixtures();
    assert!(f.provenance.contains("scikit-image"));
    let img = |data: &'static [f32]| ImageRef {
        width: f.width,
        height: f.height,
        channels: f.channels,
        data,
    };
    let a: &'static [f32] = Box::leak(f.a.clone().into_boxed_slice());
    assert_eq!(f.cases.len(), 10);
    for case in &f.cases {
        let b: &'static [f32] = Box::leak(case.b.clone().into_boxed_slice());
        let got = ssim(&img(a), &img(b), case.data_range).unwrap();
        // The fixtures hold f32-rounded samples; scikit-image ran in f64.
        assert!(
            (got - case.ssim).abs() < 1e-5,
            "{}: ssim {got} vs {}",
            case.name,
            case.ssim
        );
        let got = mse(&img(a), &img(b)).unwrap();
        assert!(
            (got - case.mse).abs() < 1e-7,
            "{}: mse {got} vs {}",
            case.name,
            case.mse
        );
    }
}

#[test]
fn bad_inputs_are_typed_errors() {
    let a = vec![0.5f32; 12 * 12];
    let small = ImageRef {
        width: 12,
        height: 12,
        channels: 1,
        data: &a,
    };
    assert!(matches!(
        ssim(&small, &small, 0.0),
        Err(MetricError::DataRange(_))
    ));
    assert!(matches!(
        ssim(&small, &small, f64::NAN),
        Err(MetricError::DataRange(_))
    ));
    let tiny = ImageRef {
        width: 10,
        height: 14,
        channels: 1,
        data: &a[..140],
    };
    assert!(matches!(
        ssim(&tiny, &tiny, 1.0),
        Err(MetricError::TooSmall { .. })
    ));
    let other = ImageRef {
        width: 14,
        height: 10,
        channels: 1,
        data: &a[..140],
    };
    assert!(matches!(
        mse(&tiny, &other),
        Err(MetricError::ShapeMismatch { .. })
    ));
    let mut nan = a.clone();
    nan[7] = f32::NAN;
    let with_nan = ImageRef {
        width: 12,
        height: 12,
        channels: 1,
        data: &nan,
    };
    assert!(matches!(
        mse(&small, &with_nan),
        Err(MetricError::NotFinite { index: 7, .. })
    ));
    // Constant images: SSIM is defined (1 for equal ones), never NaN.
    assert!((ssim(&small, &small, 1.0).unwrap() - 1.0).abs() < 1e-12);
}
