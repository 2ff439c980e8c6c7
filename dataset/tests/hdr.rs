//! Radiance HDR decoding against OpenCV's writer and reader
//! (`tests/data/hdr/make_fixtures.py`).

use lightstage_dataset::envmap::read_hdr;

fn data(name: &str) -> Vec<u8> {
    std::fs::read(format!(
        "{}/tests/data/hdr/{name}",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

#[test]
fn rle_and_flat_files_decode_as_opencv_decodes_them() {
    let expected: serde_json::Value = serde_json::from_slice(&data("expected.json")).unwrap();
    assert!(expected["provenance"].as_str().unwrap().contains("OpenCV"));
    for name in ["sky_rle.hdr", "sky_flat.hdr"] {
        let map = read_hdr(&data(name)).unwrap();
        assert_eq!((map.width, map.height), (40, 6));
        let want: Vec<f64> = serde_json::from_value(expected[name].clone()).unwrap();
        let got: Vec<f64> = map.texels.iter().flatten().map(|&v| f64::from(v)).collect();
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(
                (g - w).abs() <= 1e-6 * w.abs().max(1e-3),
                "{name} sample {i}: {g} vs {w}"
            );
        }
        // The sun survives at its magnitude; the black texel stays black.
        assert!(map.texels[2 * 40 + 5][0] > 9.0e5);
        assert_eq!(map.texels[4 * 40 + 7], [0.0; 3]);
        map.check().unwrap();
    }
}

#[test]
fn a_truncated_rle_file_is_an_error_not_a_panic() {
    let bytes = data("sky_rle.hdr");
    for cut in (40..bytes.len()).step_by(7) {
        assert!(read_hdr(&bytes[..cut]).is_err(), "cut at {cut}");
    }
}
