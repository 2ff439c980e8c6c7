//! OLAT directories: extracted from a take's single-light frames
//! ([`olat_from_take`]), written ([`write_olat_dir`]) and read back, from a
//! local directory ([`read_olat_dir`]) or through an [`ExportDest`]
//! ([`read_olat_dest`], e.g. an `s3://` prefix). The format is
//! [`OlatManifest`] and `docs/relighting.md`.
//!
//! An [`OlatError`] names its subject (a file, a camera, a frame) and
//! carries the cause as its source: print the chain (anyhow's `{:#}`) to
//! see both.

use std::collections::HashMap;
use std::path::Path;

use lightstage_patterns::{Plan, PlanError};
use lightstage_schemas::{CameraFrameStatus, StepKind};
use lightstage_take::{FrameSlot, MultiPartTake, TakeError};

use crate::demosaic::{DemosaicError, Method, demosaic};
use crate::dest::ExportDest;
use crate::export::ExportError;
use crate::openexr::{self, OpenExrError, RgbImage};
use crate::relight::{
    OLAT_FORMAT, OLAT_MANIFEST, OLAT_VERSION, OlatBasis, OlatLight, OlatManifest,
    OlatManifestLight, RelightError, olat_file_name,
};

/// The largest `olat.json` and OLAT image read through a destination.
pub const MAX_OLAT_FILE_BYTES: u64 = 1 << 30;

#[derive(Debug, thiserror::Error)]
pub enum OlatError {
    /// One file of an OLAT directory (its index or an image), by its path
    /// or its destination's location.
    #[error("{file}")]
    File {
        file: String,
        #[source]
        problem: OlatFileError,
    },
    /// The camera asked for, in the take.
    #[error("camera {camera}")]
    Camera {
        camera: u32,
        #[source]
        problem: OlatCameraError,
    },
    /// The take's config and calibration give no plan.
    #[error("the take's plan")]
    Plan(#[source] PlanError),
    #[error("frame {frame}")]
    Demosaic {
        frame: u64,
        #[source]
        source: DemosaicError,
    },
    #[error(
        "take {take_id}: no good single-light pattern frame for camera {camera} ({missing} missing)"
    )]
    NoSingleLightFrames {
        take_id: String,
        camera: u32,
        missing: usize,
    },
    /// The basis's image `index` for the manifest's entry of that index.
    #[error("basis image {index}: the basis holds {len} images")]
    BasisImage { index: usize, len: usize },
    #[error(transparent)]
    Take(#[from] TakeError),
    #[error(transparent)]
    Relight(#[from] RelightError),
    /// The destination itself (a bucket's own errors name their location).
    #[error(transparent)]
    Dest(#[from] ExportError),
}

/// What is wrong with one file of an OLAT directory ([`OlatError::File`]).
#[derive(Debug, thiserror::Error)]
pub enum OlatFileError {
    #[error("not there")]
    Missing,
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error("format {format:?} version {version}, expected {OLAT_FORMAT:?} version {OLAT_VERSION}")]
    Format { format: String, version: u32 },
    #[error("{width}x{height}, olat.json says {manifest_width}x{manifest_height}")]
    Size {
        width: usize,
        height: usize,
        manifest_width: usize,
        manifest_height: usize,
    },
    #[error(transparent)]
    Exr(#[from] OpenExrError),
    #[error(transparent)]
    Relight(#[from] RelightError),
}

/// Why a camera's frames cannot be read ([`OlatError::Camera`]).
#[derive(Debug, thiserror::Error)]
pub enum OlatCameraError {
    #[error("not in the take's calibration")]
    NotCalibrated,
    #[error(transparent)]
    Take(#[from] TakeError),
}

fn file_error(file: impl Into<String>, problem: impl Into<OlatFileError>) -> OlatError {
    OlatError::File {
        file: file.into(),
        problem: problem.into(),
    }
}

/// A linear RGB image, samples interleaved (`R G B R G B ...`, row-major,
/// top row first): what an OLAT basis holds per light.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearRgb {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<f32>,
}

/// Reads a linear RGB image from an EXR through the one reader
/// ([`openexr::decode_rgb`], bounded by the file's size).
pub fn read_exr_linear(bytes: &[u8]) -> Result<LinearRgb, OpenExrError> {
    let img = openexr::decode_rgb(bytes)?;
    Ok(LinearRgb {
        width: img.width,
        height: img.height,
        rgb: img.pixels.into_iter().flatten().collect(),
    })
}

/// Reads an OLAT directory into a basis.
pub fn read_olat_dir(dir: &Path) -> Result<(OlatManifest, OlatBasis), OlatError> {
    let index = dir.join(OLAT_MANIFEST);
    let index_name = index.display().to_string();
    let text = std::fs::read_to_string(&index).map_err(|e| file_error(&index_name, e))?;
    let manifest: OlatManifest =
        serde_json::from_str(&text).map_err(|e| file_error(&index_name, e))?;
    read_basis(manifest, &index_name, |manifest, i| {
        let path = manifest
            .entry_path(dir, i)
            .map_err(|e| file_error(&index_name, e))?;
        let file = path.display().to_string();
        match std::fs::read(&path) {
            Ok(bytes) => Ok((file, bytes)),
            Err(e) => Err(file_error(file, e)),
        }
    })
}

/// An OLAT directory through a destination (an `s3://` prefix): the
/// index, then each image it names, confined to the prefix; each read is
/// at most [`MAX_OLAT_FILE_BYTES`].
pub fn read_olat_dest(dest: &dyn ExportDest) -> Result<(OlatManifest, OlatBasis), OlatError> {
    let index = dest.location(OLAT_MANIFEST);
    let text = dest
        .read(OLAT_MANIFEST, MAX_OLAT_FILE_BYTES)?
        .ok_or_else(|| file_error(&index, OlatFileError::Missing))?;
    let manifest: OlatManifest =
        serde_json::from_slice(&text).map_err(|e| file_error(&index, e))?;
    read_basis(manifest, &index, |manifest, i| {
        // Relative to the prefix, without `..` (checked as for a directory).
        let rel = manifest
            .entry_path(Path::new(""), i)
            .map_err(|e| file_error(&index, e))?;
        let rel = rel.to_string_lossy().replace('\\', "/");
        let file = dest.location(&rel);
        match dest.read(&rel, MAX_OLAT_FILE_BYTES)? {
            Some(bytes) => Ok((file, bytes)),
            None => Err(file_error(file, OlatFileError::Missing)),
        }
    })
}

/// The basis of `manifest` (whose index is `index`): `read(manifest, i)`
/// gives entry `i`'s name and bytes.
fn read_basis(
    manifest: OlatManifest,
    index: &str,
    mut read: impl FnMut(&OlatManifest, usize) -> Result<(String, Vec<u8>), OlatError>,
) -> Result<(OlatManifest, OlatBasis), OlatError> {
    check_olat_format(&manifest).map_err(|e| file_error(index, e))?;
    let mut basis =
        OlatBasis::new(manifest.width, manifest.height).map_err(|e| file_error(index, e))?;
    for (i, entry) in manifest.lights.iter().enumerate() {
        let (file, bytes) = read(&manifest, i)?;
        let lin = read_exr_linear(&bytes).map_err(|e| file_error(&file, e))?;
        check_olat_size(&manifest, &lin).map_err(|e| file_error(&file, e))?;
        basis
            .push(entry.light.clone(), lin.rgb)
            .map_err(|e| file_error(file, e))?;
    }
    Ok((manifest, basis))
}

fn check_olat_format(manifest: &OlatManifest) -> Result<(), OlatFileError> {
    if manifest.format != OLAT_FORMAT || manifest.version != OLAT_VERSION {
        return Err(OlatFileError::Format {
            format: manifest.format.clone(),
            version: manifest.version,
        });
    }
    Ok(())
}

fn check_olat_size(manifest: &OlatManifest, lin: &LinearRgb) -> Result<(), OlatFileError> {
    if (lin.width, lin.height) != (manifest.width, manifest.height) {
        return Err(OlatFileError::Size {
            width: lin.width,
            height: lin.height,
            manifest_width: manifest.width,
            manifest_height: manifest.height,
        });
    }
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
pub fn olat_from_take(
    take: &MultiPartTake,
    camera: u32,
    black_level_dn: Option<f64>,
    method: Method,
) -> Result<(OlatManifest, OlatBasis), OlatError> {
    let camera_error = |problem| OlatError::Camera { camera, problem };
    let m = &take.manifest;
    let cal = m
        .calibration
        .camera(camera)
        .ok_or_else(|| camera_error(OlatCameraError::NotCalibrated))?;
    let (w, h) = (cal.width as usize, cal.height as usize);
    let format = cal.pixel_format;
    let black_level_dn = black_level_dn.unwrap_or(cal.black_level_dn);
    let frames = take.camera(camera).map_err(|e| camera_error(e.into()))?;
    let plan = Plan::new(&m.calibration, &m.config).map_err(OlatError::Plan)?;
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
        let rgb =
            demosaic(&linear, w, h, format, method).map_err(|source| OlatError::Demosaic {
                frame: step.frame,
                source,
            })?;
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
        return Err(OlatError::NoSingleLightFrames {
            take_id: m.take_id.clone(),
            camera,
            missing: missing.len(),
        });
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

/// Writes an OLAT directory under `sub` (`""`, or a prefix ending in `/`)
/// of `dest`: the images (RGB FLOAT EXR, uncompressed), then the index.
pub fn write_olat_dir(
    dest: &dyn ExportDest,
    sub: &str,
    manifest: &OlatManifest,
    basis: &OlatBasis,
) -> Result<(), OlatError> {
    for (j, entry) in manifest.lights.iter().enumerate() {
        let rgb = basis.image(j).ok_or(OlatError::BasisImage {
            index: j,
            len: basis.len(),
        })?;
        let img = RgbImage {
            width: basis.width(),
            height: basis.height(),
            pixels: rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
        };
        let rel = format!("{sub}{}", entry.file);
        let bytes = openexr::encode_rgb_uncompressed(&img)
            .map_err(|e| file_error(dest.location(&rel), e))?;
        dest.write(&rel, &bytes)?;
    }
    let rel = format!("{sub}{OLAT_MANIFEST}");
    let text =
        serde_json::to_string_pretty(manifest).map_err(|e| file_error(dest.location(&rel), e))?;
    dest.write(&rel, (text + "\n").as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::PathBuf;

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
            tombstone: None,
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
                    t_source: None,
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
        let dest = crate::dest::LocalDest::new(&out);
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

    /// An error and its sources, joined as anyhow's `{:#}` joins them.
    fn chain(e: &dyn std::error::Error) -> String {
        let mut text = e.to_string();
        let mut cause = e.source();
        while let Some(c) = cause {
            text += &format!(": {c}");
            cause = c.source();
        }
        text
    }

    #[test]
    fn bad_olat_directories_and_cameras_are_errors_naming_the_file_or_the_camera() {
        let root = tempfile::tempdir().unwrap();
        let (dir, _) = olat_take(root.path(), u64::MAX);
        let take = MultiPartTake::open(&dir, &Default::default()).unwrap();
        let err = olat_from_take(&take, 9, None, Method::Bilinear).unwrap_err();
        assert!(matches!(
            err,
            OlatError::Camera {
                camera: 9,
                problem: OlatCameraError::NotCalibrated
            }
        ));
        assert_eq!(chain(&err), "camera 9: not in the take's calibration");
        // Camera 1 is calibrated but not recorded.
        let err = olat_from_take(&take, 1, None, Method::Bilinear).unwrap_err();
        assert!(
            matches!(
                err,
                OlatError::Camera {
                    camera: 1,
                    problem: OlatCameraError::Take(_)
                }
            ),
            "{err:?}"
        );

        let (manifest, basis) = olat_from_take(&take, 0, None, Method::Bilinear).unwrap();
        let out = root.path().join("olat");
        let dest = crate::dest::LocalDest::new(&out);
        write_olat_dir(&dest, "", &manifest, &basis).unwrap();
        let index = out.join(OLAT_MANIFEST);
        let file = |name: &str| out.join(name).display().to_string();
        let write_index = |m: &OlatManifest| {
            std::fs::write(&index, serde_json::to_string(m).unwrap()).unwrap();
        };

        let mut bad = manifest.clone();
        bad.version = 2;
        write_index(&bad);
        let err = read_olat_dir(&out).unwrap_err();
        assert_eq!(
            chain(&err),
            format!(
                "{}: format \"lightstage-olat\" version 2, expected \"lightstage-olat\" version 1",
                index.display()
            )
        );
        // The same through the destination reader.
        assert_eq!(chain(&read_olat_dest(&dest).unwrap_err()), chain(&err));

        let mut bad = manifest.clone();
        bad.width = 9;
        write_index(&bad);
        let first = &manifest.lights[0].file;
        let err = read_olat_dir(&out).unwrap_err();
        assert!(
            matches!(
                &err,
                OlatError::File {
                    problem: OlatFileError::Size {
                        width: 8,
                        height: 6,
                        ..
                    },
                    ..
                }
            ),
            "{err:?}"
        );
        assert_eq!(
            chain(&err),
            format!("{}: 8x6, olat.json says 9x6", file(first))
        );

        write_index(&manifest);
        std::fs::remove_file(out.join(first)).unwrap();
        let err = read_olat_dest(&dest).unwrap_err();
        assert_eq!(chain(&err), format!("{}: not there", file(first)));
        let err = read_olat_dir(&out).unwrap_err();
        assert!(
            matches!(&err, OlatError::File { file: f, problem: OlatFileError::Io(_) } if *f == file(first)),
            "{err:?}"
        );

        std::fs::remove_file(&index).unwrap();
        let err = read_olat_dest(&dest).unwrap_err();
        assert_eq!(chain(&err), format!("{}: not there", index.display()));
    }
}
