//! `lightstage sim render`: PNG mosaics, EXR linear images, and errors.

use std::process::{Command, Output};

fn lightstage(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn ok(args: &[&str]) {
    let out = lightstage(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn refused(args: &[&str]) -> String {
    let out = lightstage(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "one line: {err:?}");
    err
}

fn read_png(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Grayscale);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn renders_a_mosaic_png_and_a_linear_exr() {
    let dir = tempfile::tempdir().unwrap();
    let png_path = dir.path().join("f.png");
    let p = png_path.to_str().unwrap();
    ok(&[
        "sim", "render", "--dome", "sim", "--camera", "70", "--lights", "1,2,3", "--scale", "1/64",
        "--out", p,
    ]);
    let (w, h, a) = read_png(&png_path);
    assert_eq!((w, h), (42, 64));
    assert!(a.iter().any(|v| *v > 4), "some pixel is lit");
    // Deterministic per seed; another seed changes the noise.
    ok(&[
        "sim", "render", "--dome", "sim", "--camera", "70", "--lights", "1,2,3", "--scale", "1/64",
        "--out", p,
    ]);
    assert_eq!(read_png(&png_path).2, a);
    ok(&[
        "sim", "render", "--dome", "sim", "--camera", "70", "--lights", "1,2,3", "--scale", "1/64",
        "--seed", "9", "--out", p,
    ]);
    assert_ne!(read_png(&png_path).2, a);
    ok(&[
        "sim",
        "render",
        "--dome",
        "sim",
        "--camera",
        "70",
        "--lights",
        "1,2,3",
        "--scale",
        "1/64",
        "--noise",
        "off",
        "--gain-db",
        "1e9",
        "--out",
        p,
    ]);
    assert!(read_png(&png_path).2.iter().all(|v| *v == 4 || *v == 255));

    // EXR: linear; half the level gives half the image.
    let e1 = dir.path().join("a.exr");
    let e2 = dir.path().join("b.exr");
    ok(&[
        "sim",
        "render",
        "--dome",
        "sim",
        "--camera",
        "70",
        "--lights",
        "1,2",
        "--levels",
        "1,0.5",
        "--scale",
        "1/64",
        "--out",
        e1.to_str().unwrap(),
    ]);
    ok(&[
        "sim",
        "render",
        "--dome",
        "sim",
        "--camera",
        "70",
        "--lights",
        "1,2",
        "--levels",
        "0.5,0.25",
        "--scale",
        "1/64",
        "--out",
        e2.to_str().unwrap(),
    ]);
    let read = |p: &std::path::Path| {
        let c = lightstage_dataset::openexr::decode_channels(&std::fs::read(p).unwrap()).unwrap();
        lightstage_simulator::render::ExrImage {
            width: c.width as u32,
            height: c.height as u32,
            channels: c.channels,
        }
    };
    let (a, b) = (read(&e1), read(&e2));
    assert_eq!((a.width, a.height), (42, 64));
    let (ga, gb) = (a.channel("G").unwrap(), b.channel("G").unwrap());
    assert!(ga.iter().any(|v| *v > 0.0));
    for (x, y) in ga.iter().zip(gb) {
        assert!((x - 2.0 * y).abs() <= 1e-5 * x.abs().max(1e-6));
    }

    // An environment map from a file, plus the ground-truth buffers.
    let env = dir.path().join("env.exr");
    let sky = lightstage_simulator::render::LinearImage {
        width: 8,
        height: 4,
        rgb: vec![1.0; 96],
    };
    sky.write_exr(&env).unwrap();
    let g = dir.path().join("g.exr");
    let lit = dir.path().join("env-lit.exr");
    ok(&[
        "sim",
        "render",
        "--dome",
        "sim",
        "--camera",
        "70",
        "--envmap",
        env.to_str().unwrap(),
        "--scale",
        "1/64",
        "--gbuffer",
        g.to_str().unwrap(),
        "--out",
        lit.to_str().unwrap(),
    ]);
    assert!(read(&lit).channel("R").unwrap().iter().any(|v| *v > 0.1));
    assert!(read(&g).channel("A").unwrap().contains(&1.0));
}

#[test]
fn renders_from_a_calibration_file() {
    let dir = tempfile::tempdir().unwrap();
    let dome = dir.path().join("dome.json");
    ok(&[
        "dome",
        "sim",
        "--lights",
        "40",
        "--cameras",
        "3",
        "--out",
        dome.to_str().unwrap(),
    ]);
    let out = dir.path().join("f.png");
    ok(&[
        "sim",
        "render",
        "--dome",
        dome.to_str().unwrap(),
        "--camera",
        "1",
        "--lights",
        "0,5,9",
        "--scale",
        "1/64",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (w, h, px) = read_png(&out);
    assert_eq!((w, h), (42, 64));
    assert!(px.iter().any(|v| *v > 4));
    // Light 40 does not exist in this 40-light dome.
    assert!(
        refused(&[
            "sim",
            "render",
            "--dome",
            dome.to_str().unwrap(),
            "--camera",
            "1",
            "--lights",
            "40",
            "--scale",
            "1/64",
            "--out",
            out.to_str().unwrap()
        ])
        .contains("light 40")
    );
}

#[test]
fn bad_arguments_name_the_argument() {
    // Exposure (a duration) and gain are bounded by their parsers.
    for (flag, value, limit) in [
        ("--exposure-us", "inf", "[0, 10000000]"),
        ("--exposure-us", "1e300", "[0, 10000000]"),
        ("--gain-db", "nan", "a finite number"),
        ("--gain-db", "inf", "a finite number"),
    ] {
        let msg = refused(&[
            "sim", "render", "--dome", "sim", "--camera", "1", "--out", "x.png", flag, value,
        ]);
        assert!(
            msg.contains(flag) && msg.contains(limit),
            "{flag} {value}: {msg}"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.png");
    let p = p.to_str().unwrap();
    let base = ["sim", "render", "--dome", "sim", "--scale", "1/64"];
    let run = |extra: &[&str]| refused(&[&base[..], extra].concat());
    assert!(run(&["--camera", "999", "--lights", "1", "--out", p]).contains("camera 999"));
    assert!(run(&["--camera", "1", "--lights", "9999", "--out", p]).contains("light 9999"));
    assert!(
        run(&[
            "--camera", "1", "--lights", "1", "--levels", "2", "--out", p
        ])
        .contains("level 2")
    );
    assert!(
        run(&[
            "--camera", "1", "--lights", "1,2", "--levels", "1,1,1", "--out", p
        ])
        .contains("--levels")
    );
    assert!(run(&["--camera", "1", "--lights", "1", "--out", "x.jpg"]).contains(".png or .exr"));
    assert!(run(&["--camera", "1", "--out", p]).contains("--lights"));
    assert!(
        refused(&[
            "sim", "render", "--dome", "sim", "--camera", "1", "--lights", "1", "--scale", "3",
            "--out", p
        ])
        .contains("--scale")
    );
}
