//! `lightstage relight` (an OLAT directory under an env map) and
//! `lightstage sim olat` (an OLAT directory from the simulator's ground
//! truth). The directory format is `lightstage_dataset::relight::OlatManifest`
//! and `docs/relighting.md`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use lightstage_dataset::envmap::{self, EnvMap, Sanitize};
use lightstage_dataset::relight::{
    OLAT_FORMAT, OLAT_MANIFEST, OLAT_VERSION, OlatBasis, OlatLight, OlatManifest,
    OlatManifestLight, olat_file_name,
};
use lightstage_schemas::DomeCalibration;
use lightstage_simulator::render::{CI_SCALE, LinearImage, Renderer, SubjectConfig, exr};

use crate::plan_cmd::load_dome;
use crate::render_cmd::parse_scale;

#[derive(Debug, Args)]
pub(crate) struct RelightArgs {
    /// An OLAT directory: `olat.json` and one EXR per light.
    #[arg(long)]
    olat: PathBuf,
    /// A lat-long env map, `.exr` (RGB FLOAT) or `.hdr` (Radiance).
    #[arg(long)]
    envmap: PathBuf,
    /// Zero NaN, infinite and negative texels (and report how many)
    /// instead of refusing the map.
    #[arg(long)]
    sanitize: bool,
    /// Directions per texel along each axis when assigning texels to lights.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=16))]
    supersample: u32,
    /// Threads for the weighted sum.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=256))]
    threads: u32,
    /// The relit image, linear float RGB.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
pub(crate) struct SimOlatArgs {
    /// Calibration file, or `sim` for the default simulated dome.
    #[arg(long, default_value = "sim")]
    dome: String,
    #[arg(long)]
    camera: u32,
    /// Resolution as a fraction of the sensor, `1/32` or `0.03125`.
    #[arg(long, default_value_t = CI_SCALE, value_parser = parse_scale)]
    scale: f64,
    /// Comma-separated light ids (default: every light of the dome).
    #[arg(long, value_delimiter = ',')]
    lights: Option<Vec<u32>>,
    /// The directory to write (created if missing).
    #[arg(long)]
    out: PathBuf,
}

/// Reads a lat-long map by extension: EXR through the simulator's reader
/// (until the dataset crate has its own), HDR through the dataset's.
pub(crate) fn read_envmap(path: &Path) -> anyhow::Result<EnvMap> {
    let what = || format!("--envmap {}", path.display());
    let bytes = std::fs::read(path).with_context(what)?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("hdr") => Ok(envmap::read_hdr(&bytes).with_context(what)?),
        Some("exr") => {
            let img = exr::decode(&bytes).with_context(what)?;
            let lin = LinearImage::from_exr(&img).with_context(what)?;
            Ok(EnvMap {
                width: lin.width as usize,
                height: lin.height as usize,
                texels: lin
                    .rgb
                    .chunks_exact(3)
                    .map(|p| [p[0], p[1], p[2]])
                    .collect(),
            })
        }
        _ => bail!(
            "--envmap {}: the name must end in .exr or .hdr",
            path.display()
        ),
    }
}

/// Reads an OLAT directory into a basis.
pub(crate) fn read_olat_dir(dir: &Path) -> anyhow::Result<(OlatManifest, OlatBasis)> {
    let index = dir.join(OLAT_MANIFEST);
    let text =
        std::fs::read_to_string(&index).with_context(|| format!("--olat {}", index.display()))?;
    let manifest: OlatManifest =
        serde_json::from_str(&text).with_context(|| format!("--olat {}", index.display()))?;
    if manifest.format != OLAT_FORMAT || manifest.version != OLAT_VERSION {
        bail!(
            "--olat {}: format {:?} version {}, expected {OLAT_FORMAT:?} version {OLAT_VERSION}",
            index.display(),
            manifest.format,
            manifest.version
        );
    }
    let mut basis = OlatBasis::new(manifest.width, manifest.height)
        .with_context(|| format!("--olat {}", index.display()))?;
    for entry in &manifest.lights {
        let path = dir.join(&entry.file);
        let what = || format!("--olat {}", path.display());
        let img = exr::decode(&std::fs::read(&path).with_context(what)?).with_context(what)?;
        let lin = LinearImage::from_exr(&img).with_context(what)?;
        if (lin.width as usize, lin.height as usize) != (manifest.width, manifest.height) {
            bail!(
                "--olat {}: {}x{}, olat.json says {}x{}",
                path.display(),
                lin.width,
                lin.height,
                manifest.width,
                manifest.height
            );
        }
        basis
            .push(entry.light.clone(), lin.rgb)
            .with_context(what)?;
    }
    Ok((manifest, basis))
}

pub(crate) fn relight(args: &RelightArgs) -> anyhow::Result<()> {
    if !args
        .out
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("exr"))
    {
        bail!("--out {}: the name must end in .exr", args.out.display());
    }
    let (_, basis) = read_olat_dir(&args.olat)?;
    let mut env = read_envmap(&args.envmap)?;
    if args.sanitize {
        let n = env.sanitize(Sanitize::Zero);
        if n > 0 {
            eprintln!("--sanitize: zeroed {n} bad texel channels");
        }
    }
    let t = Instant::now();
    let weights = basis
        .envmap_weights(&env, args.supersample as usize)
        .with_context(|| format!("--envmap {}", args.envmap.display()))?;
    let weights_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut rgb = vec![0.0f32; basis.samples()];
    let t = Instant::now();
    let used = basis.relight_into(&weights, &mut rgb, args.threads as usize)?;
    let sum_ms = t.elapsed().as_secs_f64() * 1e3;
    let img = LinearImage {
        width: basis.width() as u32,
        height: basis.height() as u32,
        rgb,
    };
    img.write_exr(&args.out)
        .with_context(|| format!("--out {}", args.out.display()))?;
    println!(
        "relit {}x{} from {used} of {} lights: weights {weights_ms:.2} ms, sum {sum_ms:.2} ms",
        basis.width(),
        basis.height(),
        basis.len()
    );
    Ok(())
}

/// The noise-free OLAT images (level 1) of one camera, in memory.
pub(crate) fn sim_basis(
    renderer: &Renderer,
    dome: &DomeCalibration,
    camera: u32,
    light_ids: Option<&[u32]>,
) -> anyhow::Result<OlatBasis> {
    let (w, h) = renderer.size(camera).context("--camera")?;
    let mut basis = OlatBasis::new(w as usize, h as usize)?;
    for l in &dome.lights {
        if light_ids.is_some_and(|ids| !ids.contains(&l.id)) {
            continue;
        }
        let img = renderer
            .render_linear(camera, &[(l.id, 1.0)], 0)
            .with_context(|| format!("light {}", l.id))?;
        basis.push(
            OlatLight {
                id: l.id,
                position_mm: l.position_mm,
                rgb_gain: l.rgb_gain,
            },
            img.rgb,
        )?;
    }
    if let Some(ids) = light_ids
        && let Some(id) = ids
            .iter()
            .find(|id| !dome.lights.iter().any(|l| l.id == **id))
    {
        bail!("--lights: light {id} is not in the calibration");
    }
    Ok(basis)
}

pub(crate) fn sim_olat(args: &SimOlatArgs) -> anyhow::Result<()> {
    let dome = load_dome(&args.dome)?;
    let renderer =
        Renderer::new(&dome, SubjectConfig::static_neutral(), args.scale).context("--scale")?;
    let basis = sim_basis(&renderer, &dome, args.camera, args.lights.as_deref())?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let mut lights = Vec::with_capacity(basis.len());
    for (j, light) in basis.lights().iter().enumerate() {
        let file = olat_file_name(light.id);
        let img = LinearImage {
            width: basis.width() as u32,
            height: basis.height() as u32,
            rgb: basis.image(j).context("basis image")?.to_vec(),
        };
        img.write_exr(&args.out.join(&file))
            .with_context(|| format!("--out {}", args.out.display()))?;
        lights.push(OlatManifestLight {
            light: light.clone(),
            file,
        });
    }
    let manifest = OlatManifest {
        format: OLAT_FORMAT.into(),
        version: OLAT_VERSION,
        width: basis.width(),
        height: basis.height(),
        camera_id: Some(args.camera),
        source: format!(
            "simulator ground truth: static neutral subject, scale {}",
            args.scale
        ),
        dome_radius_mm: dome.radius_mm,
        lights,
    };
    let text = serde_json::to_string_pretty(&manifest)?;
    std::fs::write(args.out.join(OLAT_MANIFEST), text + "\n")
        .with_context(|| format!("--out {}", args.out.display()))?;
    println!(
        "wrote {} OLAT images of {}x{} to {}",
        basis.len(),
        basis.width(),
        basis.height(),
        args.out.display()
    );
    Ok(())
}
