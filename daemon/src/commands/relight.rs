//! `lightstage relight` (an OLAT directory under an env map),
//! `lightstage sim olat` (an OLAT directory from the simulator's ground
//! truth) and `lightstage olat` (one from a take, or one per camera as a
//! job). The directory format is `lightstage_dataset::relight::OlatManifest`
//! and `docs/relighting.md`; the extraction from a take and the directory's
//! reading and writing are `lightstage_dataset::olat`, and this file adds
//! the flags, the job, the flag names in the errors and the printing.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, anyhow, bail};
use clap::{Args, ValueEnum};
use lightstage_dataset::demosaic::Method;
use lightstage_dataset::dest::ExportDest;
use lightstage_dataset::envmap::{self, EnvMap, EnvMapError, Sanitize};
use lightstage_dataset::export::{TASKS_DIR, cameras_done, done_marker};
use lightstage_dataset::olat::{
    OlatError, olat_from_take, read_olat_dest, read_olat_dir, write_olat_dir,
};
use lightstage_dataset::relight::{
    OLAT_FORMAT, OLAT_MANIFEST, OLAT_VERSION, OlatBasis, OlatManifest, OlatManifestLight,
    olat_file_name,
};
use lightstage_jobs::{TaskWork, WorkError};
use lightstage_simulator::render::{CI_SCALE, LinearImage, Renderer, SubjectConfig};
use lightstage_take::MultiPartTake;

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

/// Reads a lat-long map by extension, EXR or HDR, through the dataset's
/// reader; its errors as the `--envmap` argument's.
fn read_envmap_arg(path: &Path) -> anyhow::Result<EnvMap> {
    envmap::read_envmap(path).map_err(|e| match e {
        EnvMapError::Extension { .. } => anyhow!(
            "--envmap {}: the name must end in .exr or .hdr",
            path.display()
        ),
        EnvMapError::Io { message, .. } => anyhow!("--envmap {}: {message}", path.display()),
        e => anyhow::Error::new(e).context(format!("--envmap {}", path.display())),
    })
}

/// Reads an OLAT directory, local or in a bucket, into a basis.
pub(crate) fn read_olat(address: &Address) -> anyhow::Result<(OlatManifest, OlatBasis)> {
    match address {
        Address::Local(dir) => read_olat_dir(dir),
        Address::S3(_) => read_olat_dest(crate::address::export_dest(address)?.as_ref()),
    }
    .map_err(|e| match e {
        // What the reader says of a file, as the `--olat` argument's.
        OlatError::File { file, problem } => {
            anyhow::Error::new(problem).context(format!("--olat {file}"))
        }
        e => e.into(),
    })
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
    let mut env = read_envmap_arg(&args.envmap)?;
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

/// The take's OLAT images for `camera` (`olat::olat_from_take`); its
/// camera errors as the `--camera` argument's.
fn olat_of_camera(
    take: &MultiPartTake,
    camera: u32,
    black_level_dn: Option<f64>,
    method: Method,
) -> anyhow::Result<(OlatManifest, OlatBasis)> {
    olat_from_take(take, camera, black_level_dn, method).map_err(|e| match e {
        OlatError::Camera { camera, problem } => {
            anyhow::Error::new(problem).context(format!("--camera {camera}"))
        }
        e => e.into(),
    })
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
    let (manifest, basis) = olat_of_camera(&take, camera, args.black_level_dn, method)?;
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
            olat_of_camera(&self.take, camera, self.args.black_level_dn, self.method)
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
    use super::*;

    #[test]
    fn the_readers_errors_name_the_flag_and_the_file() {
        let root = tempfile::tempdir().unwrap();
        let olat = root.path().join("olat");
        let err = |dir: &Path| {
            format!(
                "{:#}",
                read_olat(&Address::Local(dir.to_owned())).unwrap_err()
            )
        };
        let index = olat.join(OLAT_MANIFEST);
        let said = err(&olat);
        assert!(
            said.starts_with(&format!("--olat {}: ", index.display())),
            "{said}"
        );
        sim_olat(&SimOlatArgs {
            dome: "sim".into(),
            camera: 0,
            scale: 1.0 / 128.0,
            lights: Some(vec![3, 50]),
            out: olat.clone(),
        })
        .unwrap();
        let image = olat.join(olat_file_name(50));
        std::fs::remove_file(&image).unwrap();
        let said = err(&olat);
        assert!(
            said.starts_with(&format!("--olat {}: ", image.display())),
            "{said}"
        );
        let map = root.path().join("map.png");
        std::fs::write(&map, b"x").unwrap();
        assert_eq!(
            format!("{:#}", read_envmap_arg(&map).unwrap_err()),
            format!(
                "--envmap {}: the name must end in .exr or .hdr",
                map.display()
            )
        );
        let map = root.path().join("absent.hdr");
        let said = format!("{:#}", read_envmap_arg(&map).unwrap_err());
        assert!(
            said.starts_with(&format!("--envmap {}: ", map.display()))
                && said.matches("absent.hdr").count() == 1,
            "{said}"
        );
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
        let relit =
            lightstage_dataset::olat::read_exr_linear(&std::fs::read(&out).unwrap()).unwrap();
        let env = envmap::read_envmap(&env_path).unwrap();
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
