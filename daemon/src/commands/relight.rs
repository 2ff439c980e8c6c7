//! `lightstage relight` (an OLAT directory under an env map) and
//! `lightstage sim olat` (an OLAT directory from the simulator's ground
//! truth). The directory format is `lightstage_dataset::relight::OlatManifest`
//! and `docs/relighting.md`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use lightstage_dataset::demosaic::{Method, demosaic};
use lightstage_dataset::dest::ExportDest;
use lightstage_dataset::envmap::{self, EnvMap, Sanitize};
use lightstage_dataset::export::{TASKS_DIR, cameras_done, done_marker};
use lightstage_dataset::openexr;
use lightstage_dataset::relight::{
    OLAT_FORMAT, OLAT_MANIFEST, OLAT_VERSION, OlatBasis, OlatLight, OlatManifest,
    OlatManifestLight, olat_file_name,
};
use lightstage_jobs::{TaskWork, WorkError};
use lightstage_patterns::Plan;
use lightstage_schemas::{CameraFrameStatus, StepKind};
use lightstage_simulator::render::{CI_SCALE, LinearImage, Renderer, SubjectConfig};
use lightstage_take::{FrameSlot, MultiPartTake};

use crate::address::Address;

use crate::commands::plan::load_dome;
use crate::commands::render::parse_scale;

#[derive(Debug, Args)]
pub(crate) struct RelightArgs {
    /// An OLAT directory: `olat.json` and one EXR per light; or its
    /// prefix in object storage, `s3://BUCKET/PREFIX` (`olat --out s3://`).
    #[arg(long, value_parser = crate::commands::export::parse_address)]
    olat: Address,
    /// A lat-long env map, `.exr` (RGB, any compression) or `.hdr` (Radiance).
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum DemosaicArg {
    Bilinear,
    Mhc,
}

#[derive(Debug, Args)]
pub(crate) struct TakeOlatArgs {
    /// The take: its directory (holding `take.json`; a multi-part take's
    /// controller directory) or its address, `s3://BUCKET/PREFIX/<take-id>`.
    #[arg(value_parser = crate::commands::export::parse_address)]
    take: Address,
    #[command(flatten)]
    parts: crate::commands::take::PartArgs,
    #[arg(
        long,
        required_unless_present = "all_cameras",
        conflicts_with = "all_cameras"
    )]
    camera: Option<u32>,
    /// Every camera of the take, one task each on `--executor`: camera ID's
    /// OLAT directory is `OUT/cam{ID}`, and `OUT/olat_cameras.json` lists
    /// them (docs/jobs.md). OUT must be new or empty.
    #[arg(long)]
    all_cameras: bool,
    #[command(flatten)]
    exec: super::args::ExecutorArgs,
    /// With `--all-cameras`: run one task (`N`: the N-th camera of the
    /// take) or the finish step (`finish`) and exit; what Slurm runs.
    #[arg(long, value_parser = lightstage_jobs::parse_task, requires = "all_cameras")]
    task: Option<lightstage_jobs::TaskArg>,
    /// With `--task finish`: tasks given up on.
    #[arg(long, value_delimiter = ',', requires = "task")]
    failed_tasks: Vec<usize>,
    /// Sensor black level subtracted from every pixel, DN. Default: the
    /// camera's `black_level_dn` in the take's calibration, as `export`
    /// subtracts.
    #[arg(long, value_parser = parse_black_level)]
    black_level_dn: Option<f64>,
    #[arg(long, value_enum, default_value_t = DemosaicArg::Bilinear)]
    demosaic: DemosaicArg,
    /// The OLAT directory to write (created if missing), or a prefix in
    /// object storage, `s3://BUCKET/PREFIX`.
    #[arg(long, value_parser = crate::commands::export::parse_address)]
    out: Address,
}

/// A black level in DN, in the range a calibration allows.
fn parse_black_level(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=65_535.0).contains(&v) => Ok(v),
        _ => Err(format!("{s} is not a number of DN in [0, 65535]")),
    }
}

/// Reads a linear RGB image from an EXR through the one reader
/// (`lightstage_dataset::openexr`, bounded by the file's size).
pub(crate) fn read_exr_linear(bytes: &[u8]) -> anyhow::Result<LinearImage> {
    let img = openexr::decode_rgb(bytes)?;
    Ok(LinearImage {
        width: u32::try_from(img.width)?,
        height: u32::try_from(img.height)?,
        rgb: img.pixels.into_iter().flatten().collect(),
    })
}

/// Reads a lat-long map by extension, EXR or HDR, through the dataset's
/// readers.
pub(crate) fn read_envmap(path: &Path) -> anyhow::Result<EnvMap> {
    let what = || format!("--envmap {}", path.display());
    let bytes = std::fs::read(path).with_context(what)?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("hdr") => Ok(envmap::read_hdr(&bytes).with_context(what)?),
        Some("exr") => Ok(envmap::read_exr(&bytes).with_context(what)?),
        _ => bail!(
            "--envmap {}: the name must end in .exr or .hdr",
            path.display()
        ),
    }
}

/// Reads an OLAT directory, local or in a bucket, into a basis.
pub(crate) fn read_olat(address: &Address) -> anyhow::Result<(OlatManifest, OlatBasis)> {
    match address {
        Address::Local(dir) => read_olat_dir(dir),
        Address::S3(_) => read_olat_dest(crate::address::export_dest(address)?.as_ref()),
    }
}

/// The largest `olat.json` and OLAT image read from a bucket.
const MAX_OLAT_FILE_BYTES: u64 = 1 << 30;

/// An OLAT directory through a destination (an `s3://` prefix): the
/// index, then each image it names, confined to the prefix.
fn read_olat_dest(dest: &dyn ExportDest) -> anyhow::Result<(OlatManifest, OlatBasis)> {
    let index = dest.location(OLAT_MANIFEST);
    let text = dest
        .read(OLAT_MANIFEST, MAX_OLAT_FILE_BYTES)?
        .with_context(|| format!("--olat {index}: not there"))?;
    let manifest: OlatManifest =
        serde_json::from_slice(&text).with_context(|| format!("--olat {index}"))?;
    check_olat_format(&manifest, &index)?;
    let mut basis = OlatBasis::new(manifest.width, manifest.height)
        .with_context(|| format!("--olat {index}"))?;
    for (i, entry) in manifest.lights.iter().enumerate() {
        // Relative to the prefix, without `..` (checked as for a directory).
        let rel = manifest
            .entry_path(Path::new(""), i)
            .with_context(|| format!("--olat {index}"))?;
        let rel = rel.to_string_lossy().replace('\\', "/");
        let what = || format!("--olat {}", dest.location(&rel));
        let bytes = dest
            .read(&rel, MAX_OLAT_FILE_BYTES)?
            .with_context(|| format!("{}: not there", what()))?;
        let lin = read_exr_linear(&bytes).with_context(what)?;
        check_olat_size(&manifest, &lin, &what())?;
        basis
            .push(entry.light.clone(), lin.rgb)
            .with_context(what)?;
    }
    Ok((manifest, basis))
}

fn check_olat_format(manifest: &OlatManifest, index: &str) -> anyhow::Result<()> {
    if manifest.format != OLAT_FORMAT || manifest.version != OLAT_VERSION {
        bail!(
            "--olat {index}: format {:?} version {}, expected {OLAT_FORMAT:?} version {OLAT_VERSION}",
            manifest.format,
            manifest.version
        );
    }
    Ok(())
}

fn check_olat_size(manifest: &OlatManifest, lin: &LinearImage, what: &str) -> anyhow::Result<()> {
    if (lin.width as usize, lin.height as usize) != (manifest.width, manifest.height) {
        bail!(
            "{what}: {}x{}, olat.json says {}x{}",
            lin.width,
            lin.height,
            manifest.width,
            manifest.height
        );
    }
    Ok(())
}

/// Reads an OLAT directory into a basis.
pub(crate) fn read_olat_dir(dir: &Path) -> anyhow::Result<(OlatManifest, OlatBasis)> {
    let index = dir.join(OLAT_MANIFEST);
    let text =
        std::fs::read_to_string(&index).with_context(|| format!("--olat {}", index.display()))?;
    let manifest: OlatManifest =
        serde_json::from_str(&text).with_context(|| format!("--olat {}", index.display()))?;
    check_olat_format(&manifest, &index.display().to_string())?;
    let mut basis = OlatBasis::new(manifest.width, manifest.height)
        .with_context(|| format!("--olat {}", index.display()))?;
    for (i, entry) in manifest.lights.iter().enumerate() {
        let path = manifest
            .entry_path(dir, i)
            .with_context(|| format!("--olat {}", index.display()))?;
        let what = || format!("--olat {}", path.display());
        let lin = read_exr_linear(&std::fs::read(&path).with_context(what)?).with_context(what)?;
        check_olat_size(&manifest, &lin, &what())?;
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
    let (_, basis) = read_olat(&args.olat)?;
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

pub(crate) fn sim_olat(args: &SimOlatArgs) -> anyhow::Result<()> {
    let dome = load_dome(&args.dome)?;
    let renderer =
        Renderer::new(&dome, SubjectConfig::static_neutral(), args.scale).context("--scale")?;
    let basis = lightstage_studies::report::sim_basis(
        &renderer,
        &dome,
        args.camera,
        args.lights.as_deref(),
    )?;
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
        missing_frames: Vec::new(),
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

/// The OLAT images in a take: the plan is regenerated from the take's
/// config and calibration, and every pattern frame lighting exactly one
/// light is read for `camera`, black level subtracted, divided by the
/// step's level, demosaiced; a light seen in several frames gets their
/// mean. Frames the journal or the index does not mark as good are listed
/// in `missing_frames`. Units: DN above black per unit level (the take has
/// no radiometric calibration), so relit images are in DN too. The black
/// level is `black_level_dn`, or the calibration's for the camera.
pub(crate) fn olat_from_take(
    take: &MultiPartTake,
    camera: u32,
    black_level_dn: Option<f64>,
    method: Method,
) -> anyhow::Result<(OlatManifest, OlatBasis)> {
    let m = &take.manifest;
    let cal = m
        .calibration
        .camera(camera)
        .with_context(|| format!("--camera {camera}: not in the take's calibration"))?;
    let (w, h) = (cal.width as usize, cal.height as usize);
    let format = cal.pixel_format;
    let black_level_dn = black_level_dn.unwrap_or(cal.black_level_dn);
    let frames = take
        .camera(camera)
        .with_context(|| format!("--camera {camera}"))?;
    let plan = Plan::new(&m.calibration, &m.config).context("the take's plan")?;
    let journal: HashMap<u64, CameraFrameStatus> = take
        .steps()?
        .into_iter()
        .filter_map(|s| s.cameras.get(&camera).map(|st| (s.frame, *st)))
        .collect();
    let mut sums: HashMap<u32, (Vec<f64>, u32)> = HashMap::new();
    let mut missing = Vec::new();
    let mut raw = vec![0u8; w * h * format.bytes_per_pixel()];
    for step in plan.steps() {
        if step.kind != StepKind::Pattern || step.lights.len() != 1 {
            continue;
        }
        let level = f64::from(step.levels.first().copied().unwrap_or(0.0));
        if level <= 0.0 {
            continue;
        }
        let good = journal.get(&step.frame) == Some(&CameraFrameStatus::Ok)
            && frames.index(step.frame)?.slot == FrameSlot::Ok;
        if !good {
            missing.push(step.frame);
            continue;
        }
        frames.read_frame(step.frame, &mut raw)?;
        let linear: Vec<f32> = raw
            .iter()
            .map(|&dn| ((f64::from(dn) - black_level_dn) / level) as f32)
            .collect();
        let rgb = demosaic(&linear, w, h, format, method)
            .with_context(|| format!("frame {}", step.frame))?;
        let (sum, count) = sums
            .entry(step.lights[0])
            .or_insert_with(|| (vec![0.0; w * h * 3], 0));
        for (s, v) in sum.iter_mut().zip(rgb.iter().flatten()) {
            *s += f64::from(*v);
        }
        *count += 1;
    }
    let mut basis = OlatBasis::new(w, h)?;
    let mut lights = Vec::new();
    let mut per_light = 0;
    for l in &m.calibration.lights {
        let Some((sum, count)) = sums.remove(&l.id) else {
            continue;
        };
        per_light = per_light.max(count);
        let light = OlatLight {
            id: l.id,
            position_mm: l.position_mm,
            rgb_gain: l.rgb_gain,
        };
        basis.push(
            light.clone(),
            sum.iter().map(|v| (v / f64::from(count)) as f32).collect(),
        )?;
        lights.push(OlatManifestLight {
            light,
            file: olat_file_name(l.id),
        });
    }
    if basis.is_empty() {
        bail!(
            "take {}: no good single-light pattern frame for camera {camera} ({} missing)",
            m.take_id,
            missing.len()
        );
    }
    let manifest = OlatManifest {
        format: OLAT_FORMAT.into(),
        version: OLAT_VERSION,
        width: w,
        height: h,
        camera_id: Some(camera),
        source: format!(
            "take {}: up to {per_light} frames per light averaged; DN above black {black_level_dn} per unit level",
            m.take_id
        ),
        dome_radius_mm: m.calibration.radius_mm,
        lights,
        missing_frames: missing,
    };
    Ok((manifest, basis))
}

/// Writes an OLAT directory: the images, then the index.
pub(crate) fn write_olat_dir(
    dest: &dyn ExportDest,
    sub: &str,
    manifest: &OlatManifest,
    basis: &OlatBasis,
) -> anyhow::Result<()> {
    for (j, entry) in manifest.lights.iter().enumerate() {
        let img = LinearImage {
            width: basis.width() as u32,
            height: basis.height() as u32,
            rgb: basis.image(j).context("basis image")?.to_vec(),
        };
        let bytes = lightstage_simulator::render::exr::encode(&img.to_exr())?;
        dest.write(&format!("{sub}{}", entry.file), &bytes)?;
    }
    let text = serde_json::to_string_pretty(manifest)?;
    dest.write(&format!("{sub}{OLAT_MANIFEST}"), (text + "\n").as_bytes())?;
    Ok(())
}

pub(crate) fn take_olat(args: &TakeOlatArgs) -> anyhow::Result<()> {
    let method = match args.demosaic {
        DemosaicArg::Bilinear => Method::Bilinear,
        DemosaicArg::Mhc => Method::MalvarHeCutler,
    };
    let Some(camera) = args.camera else {
        return all_cameras(args, method);
    };
    let take = crate::address::open_take(&args.take, &args.parts)?;
    let (manifest, basis) = olat_from_take(&take, camera, args.black_level_dn, method)?;
    let dest = crate::address::export_dest(&args.out)?;
    write_olat_dir(dest.as_ref(), "", &manifest, &basis)?;
    if !manifest.missing_frames.is_empty() {
        eprintln!(
            "{} single-light frames missing or mismatched (listed in olat.json): {:?}",
            manifest.missing_frames.len(),
            &manifest.missing_frames[..manifest.missing_frames.len().min(10)]
        );
    }
    println!(
        "wrote {} OLAT images of {}x{} to {}",
        basis.len(),
        basis.width(),
        basis.height(),
        args.out
    );
    Ok(())
}

/// `olat --all-cameras` as a job: task `i` writes camera `cameras[i]`'s
/// OLAT directory and its done marker; the finish step writes
/// `olat_cameras.json` and removes the markers.
struct OlatWork<'a> {
    args: &'a TakeOlatArgs,
    take: MultiPartTake,
    method: Method,
    cameras: Vec<u32>,
    dest: Arc<dyn ExportDest>,
}

/// The list the finish step writes.
const OLAT_CAMERAS: &str = "olat_cameras.json";

impl TaskWork for OlatWork<'_> {
    fn tasks(&self) -> usize {
        self.cameras.len()
    }

    fn label(&self, task: usize) -> String {
        format!("camera {}", self.cameras[task])
    }

    fn run(&self, task: usize) -> Result<(), WorkError> {
        let camera = self.cameras[task];
        let marker = done_marker(camera);
        if self.dest.read(&marker, 4096)?.is_some() {
            return Ok(());
        }
        let (manifest, basis) =
            olat_from_take(&self.take, camera, self.args.black_level_dn, self.method)
                .with_context(|| format!("camera {camera}"))?;
        // A dead attempt's images are overwritten; olat.json comes last.
        write_olat_dir(
            self.dest.as_ref(),
            &format!("cam{camera}/"),
            &manifest,
            &basis,
        )?;
        let text = serde_json::json!({"camera": camera, "lights": basis.len()}).to_string();
        self.dest.write(&marker, text.as_bytes())?;
        Ok(())
    }

    fn done(&self) -> Result<Vec<bool>, WorkError> {
        Ok(cameras_done(self.dest.as_ref(), &self.cameras)?)
    }

    fn finish(&self, failed: &[usize]) -> Result<(), WorkError> {
        let done = self.done()?;
        let mut ok = Vec::new();
        let mut given_up = Vec::new();
        for (t, &camera) in self.cameras.iter().enumerate() {
            if done[t] {
                ok.push(camera);
            } else if failed.contains(&t) {
                // Whatever a dead attempt wrote goes: no half directory.
                for rel in self.dest.list(&format!("cam{camera}/"))? {
                    self.dest.remove(&rel)?;
                }
                if let Some(dir) = self
                    .args
                    .out
                    .local()
                    .map(|d| d.join(format!("cam{camera}")))
                {
                    // The emptied directory itself (a bucket has none).
                    let _ = std::fs::remove_dir(dir);
                }
                given_up.push(camera);
            } else {
                return Err(anyhow::anyhow!(
                    "finish: the task of camera {camera} has not completed (no marker under .tasks/)"
                )
                .into());
            }
        }
        let index = serde_json::json!({
            "take_id": self.take_id()?,
            "cameras": ok,
            "directories": ok.iter().map(|c| format!("cam{c}")).collect::<Vec<_>>(),
            "failed_cameras": given_up,
        });
        let text = serde_json::to_string_pretty(&index)? + "\n";
        self.dest.write(OLAT_CAMERAS, text.as_bytes())?;
        for rel in self.dest.list(TASKS_DIR)? {
            self.dest.remove(&rel)?;
        }
        Ok(())
    }

    fn finished(&self) -> Result<bool, WorkError> {
        Ok(self.dest.read(OLAT_CAMERAS, 1 << 20)?.is_some())
    }

    fn command(&self) -> Result<Vec<String>, WorkError> {
        let exe = std::env::current_exe().context("the lightstage binary's path")?;
        let mut argv = vec![
            exe.display().to_string(),
            "olat".into(),
            self.args.take.absolute()?,
        ];
        argv.extend(self.args.parts.to_args()?);
        argv.push("--all-cameras".into());
        argv.push(format!("--out={}", self.args.out.absolute()?));
        if let Some(b) = self.args.black_level_dn {
            argv.push(format!("--black-level-dn={b}"));
        }
        if let Some(v) = self.args.demosaic.to_possible_value() {
            argv.push(format!("--demosaic={}", v.get_name()));
        }
        Ok(argv)
    }
}

impl OlatWork<'_> {
    fn take_id(&self) -> anyhow::Result<String> {
        Ok(self.take.manifest.take_id.clone())
    }
}

fn all_cameras(args: &TakeOlatArgs, method: Method) -> anyhow::Result<()> {
    let take = crate::address::open_take(&args.take, &args.parts)?;
    let work = OlatWork {
        args,
        method,
        cameras: take.manifest.cameras.clone(),
        take,
        dest: crate::address::export_dest(&args.out)?,
    };
    if let Some(task) = args.task {
        return Ok(lightstage_jobs::run_task_arg(
            &work,
            task,
            &args.failed_tasks,
        )?);
    }
    if !work.dest.is_empty()? {
        bail!(
            "--out {}: not empty; write into a new or empty directory (or prefix)",
            args.out
        );
    }
    let cancel = crate::signals::cancel_flag()?;
    let report = super::progress::run_job(&work, &args.exec, "olat", &cancel)?;
    println!(
        "wrote the OLAT directories of {} of {} cameras to {}",
        work.cameras.len() - report.failed.len(),
        work.cameras.len(),
        args.out
    );
    Ok(lightstage_jobs::check_report(
        &work,
        &report,
        "olat_cameras.json lists them in failed_cameras",
    )?)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use lightstage_schemas::{
        DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, StepRecord,
        TakeLength, TakeManifest, TakeState,
    };
    use lightstage_take::{FrameIndex, TakeWriter};

    /// An OLAT take (54 frames) of a 12-light dome with 8x6 cameras: each single-light
    /// frame is flat at `black + 10 + light id`, and frame `drop` is missing.
    fn olat_take(root: &Path, drop: u64) -> (PathBuf, Vec<(u64, u32)>) {
        let mut dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 12,
            cameras: 2,
            ..SimDomeSpec::default()
        });
        for c in &mut dome.cameras {
            (c.width, c.height) = (8, 6);
        }
        let mut config = SessionConfig::new(
            PatternSpec::new(PatternKind::Olat, 1),
            TakeLength::Frames(54),
        );
        config.photosensitivity_acknowledged = true;
        let plan = Plan::new(&dome, &config).unwrap();
        let manifest = TakeManifest {
            schema_version: lightstage_schemas::SCHEMA_VERSION,
            take_id: "olat-test".into(),
            state: TakeState::Planned,
            reason: None,
            created_unix_ns: 0,
            updated_unix_ns: 0,
            software_version: "test".into(),
            config,
            plan: plan.summarize().unwrap(),
            calibration: dome,
            cameras: vec![0],
            frames_planned: 54,
            frames_journaled: 0,
            trigger: None,
            outcome: None,
        };
        let mut writer = TakeWriter::create(root, manifest).unwrap();
        let mut singles = Vec::new();
        for step in plan.steps() {
            let ok = step.frame != drop;
            if ok {
                let value = if step.lights.len() == 1 {
                    singles.push((step.frame, step.lights[0]));
                    14 + step.lights[0] as u8
                } else {
                    200
                };
                let entry = FrameIndex {
                    frame: step.frame,
                    block_id: step.frame,
                    device_timestamp_ns: step.t_ns,
                    trigger_counter: Some(step.frame as u32),
                    slot: FrameSlot::Ok,
                };
                writer
                    .camera(0)
                    .unwrap()
                    .write_frame(&entry, &[value; 48])
                    .unwrap();
            } else if step.lights.len() == 1 {
                singles.push((step.frame, step.lights[0]));
            }
            let status = if ok {
                CameraFrameStatus::Ok
            } else {
                CameraFrameStatus::Missing
            };
            writer
                .append_step(&StepRecord {
                    frame: step.frame,
                    t_ns: step.t_ns,
                    pattern: step.pattern,
                    cameras: BTreeMap::from([(0, status)]),
                    ok: None,
                })
                .unwrap();
        }
        writer.sync().unwrap();
        (root.join("olat-test"), singles)
    }

    #[test]
    fn an_olat_take_becomes_a_basis_and_missing_frames_are_listed() {
        let root = tempfile::tempdir().unwrap();
        // 54 frames: 36 pattern frames cycle the 12 lights three times.
        let (dir, singles) = olat_take(root.path(), 4);
        assert_eq!(singles.len(), 36);
        let dropped_light = singles.iter().find(|s| s.0 == 4).map(|s| s.1);
        let take = MultiPartTake::open(&dir, &Default::default()).unwrap();
        let (manifest, basis) = olat_from_take(&take, 0, Some(4.0), Method::Bilinear).unwrap();
        assert_eq!(manifest.missing_frames, vec![4]);
        assert_eq!(
            basis.len(),
            12,
            "the dropped light is seen in the second cycle"
        );
        for (j, light) in basis.lights().iter().enumerate() {
            let want = 10.0 + light.id as f32;
            let img = basis.image(j).unwrap();
            assert!(
                img.iter().all(|v| (v - want).abs() < 1e-4),
                "light {} (dropped {dropped_light:?}): {} vs {want}",
                light.id,
                img[0]
            );
        }
        // The directory round-trips through relight's reader.
        let out = root.path().join("olat");
        let dest = lightstage_dataset::dest::LocalDest::new(&out);
        write_olat_dir(&dest, "", &manifest, &basis).unwrap();
        let (back, read) = read_olat_dir(&out).unwrap();
        assert_eq!(back, manifest);
        assert_eq!(read, basis);
        // And through the destination reader a bucket's OLAT prefix uses.
        let (back, read) = read_olat_dest(&dest).unwrap();
        assert_eq!(back, manifest);
        assert_eq!(read, basis);
        assert!(olat_from_take(&take, 1, None, Method::Bilinear).is_err());
    }

    #[test]
    fn sim_olat_then_relight_writes_the_weighted_sum_and_refuses_bad_maps() {
        let root = tempfile::tempdir().unwrap();
        let olat = root.path().join("olat");
        sim_olat(&SimOlatArgs {
            dome: "sim".into(),
            camera: 0,
            scale: 1.0 / 128.0,
            lights: Some(vec![3, 50, 200, 400]),
            out: olat.clone(),
        })
        .unwrap();
        let (manifest, basis) = read_olat_dir(&olat).unwrap();
        assert_eq!(manifest.lights.len(), 4);
        assert_eq!(manifest.camera_id, Some(0));
        // A small map with one bad texel, written as EXR.
        let (mw, mh) = (16u32, 8u32);
        let mut rgb: Vec<f32> = (0..mw * mh * 3).map(|i| 0.5 + (i % 5) as f32).collect();
        let env_path = root.path().join("env.exr");
        let write_env = |rgb: &[f32]| {
            LinearImage {
                width: mw,
                height: mh,
                rgb: rgb.to_vec(),
            }
            .write_exr(&env_path)
            .unwrap();
        };
        write_env(&rgb);
        let out = root.path().join("relit.exr");
        let args = |sanitize| RelightArgs {
            olat: Address::Local(olat.clone()),
            envmap: env_path.clone(),
            sanitize,
            supersample: 2,
            threads: 2,
            out: out.clone(),
        };
        relight(&args(false)).unwrap();
        let relit = read_exr_linear(&std::fs::read(&out).unwrap()).unwrap();
        let env = read_envmap(&env_path).unwrap();
        let want = basis
            .relight(&basis.envmap_weights(&env, 2).unwrap())
            .unwrap();
        assert_eq!(relit.rgb, want.rgb);
        assert!(relit.rgb.iter().any(|v| *v > 0.0));
        rgb[7] = f32::NAN;
        write_env(&rgb);
        let err = relight(&args(false)).unwrap_err();
        assert!(format!("{err:#}").contains("--sanitize"), "{err:#}");
        relight(&args(true)).unwrap();
    }
}
