//! `lightstage camera grab` against the simulated GigE Vision camera.

use std::net::Ipv4Addr;
use std::process::Command;

use lightstage_drivers::camera::PixelFormat;
use lightstage_simulator::gige_camera::{SimGigeCamera, SimGigeConfig};
use lightstage_simulator::u3v_camera::{decode_test_image_index, test_image};

fn read_png(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Grayscale);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn grab_writes_pngs_and_metadata_and_prints_statistics() {
    let sim = SimGigeCamera::spawn(
        SimGigeConfig {
            address: Ipv4Addr::new(127, 0, 1, 21),
            frame_rate_hz: 200.0,
            ..SimGigeConfig::default()
        },
        None,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["camera", "grab", &sim.uri(), "--frames", "3", "--out"])
        .arg(dir.path())
        .args(["--width", "64", "--height", "32", "--pixel-format", "Mono8"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(stats["completed"], 3, "{stats}");
    assert_eq!(stats["failed"], 0, "{stats}");
    assert_eq!(stats["bytes"], 3 * 64 * 32, "{stats}");
    let mut last_block = None;
    for n in 0..3 {
        let meta: serde_json::Value = serde_json::from_slice(
            &std::fs::read(dir.path().join(format!("frame-{n:05}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(meta["status"], "Complete");
        assert_eq!(meta["pixel_format"], "Mono8");
        let block = meta["block_id"].as_u64().unwrap();
        if let Some(b) = last_block {
            assert_eq!(block, b + 1);
        }
        last_block = Some(block);
        let (w, h, pixels) = read_png(&dir.path().join(format!("frame-{n:05}.png")));
        assert_eq!((w, h), (64, 32));
        let index = decode_test_image_index(&pixels).unwrap();
        assert_eq!(pixels, test_image(index, 64, 32, PixelFormat::MONO8));
    }
}

#[test]
fn grab_refuses_a_non_gige_uri_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args([
            "camera",
            "grab",
            "u3v://1234:5678/S1",
            "--frames",
            "1",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("gige://HOST"), "{err}");
}
