//! Every camera backend behind one object-safe face, so the ingest threads
//! do not care whether a camera is a simulated USB3 Vision device, a real
//! one over rusb, or a GigE Vision camera on the network.

use lightstage_drivers::camera::{
    CameraControl, CameraStream, Feature, FeatureValue, Frame, PixelFormat, StreamStats,
};
use lightstage_drivers::u3v::{U3vCamera, U3vConfig, U3vControl, U3vError, U3vStream};
use lightstage_drivers::u3v::{UsbControlPipe, UsbStreamPipe};

/// What a camera is armed with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSettings {
    pub exposure_us: f64,
    pub gain_db: f64,
    /// Hardware trigger (TriggerSource Line0) or the host's software trigger.
    pub hardware_trigger: bool,
}

/// The size and format the camera will send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Geometry {
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
}

impl Geometry {
    pub fn image_bytes(&self) -> u64 {
        self.pixel_format.image_len(self.width, self.height)
    }
}

/// One opened camera, control and stream together. Errors are strings
/// because they only ever end up in a journal line or a fault event.
pub trait CameraRunner: Send {
    /// Trigger mode on, exposure and gain set; returns what it will send.
    fn arm(&mut self, settings: &CameraSettings) -> Result<Geometry, String>;
    /// AcquisitionStart (and, for USB3 Vision, the stream interface).
    fn start(&mut self) -> Result<(), String>;
    /// The next frame, or `None` when none came within `timeout_ms`.
    fn next_frame(&mut self, timeout_ms: u32) -> Result<Option<Frame>, String>;
    fn requeue(&mut self, frame: Frame);
    /// Runs the software trigger (for the software-timed fallback).
    fn trigger_software(&mut self) -> Result<(), String>;
    fn stop(&mut self) -> Result<(), String>;
    fn stats(&self) -> StreamStats;
}

fn integer(v: FeatureValue) -> Option<u32> {
    match v {
        FeatureValue::Integer(i) => u32::try_from(i).ok(),
        _ => None,
    }
}

fn enumeration(v: FeatureValue) -> Option<String> {
    match v {
        FeatureValue::Enumeration(s) => Some(s),
        _ => None,
    }
}

/// Applies `settings` through any [`CameraControl`] and reads the geometry.
pub fn arm_control<C: CameraControl>(
    control: &mut C,
    settings: &CameraSettings,
) -> Result<Geometry, String> {
    let set = |control: &mut C, f: Feature, v: FeatureValue| {
        control
            .set_feature(f, v.clone())
            .map_err(|e| format!("setting {f} to {v:?}: {e}"))
    };
    set(
        control,
        Feature::TriggerMode,
        FeatureValue::Enumeration("On".into()),
    )?;
    let source = if settings.hardware_trigger {
        "Line0"
    } else {
        "Software"
    };
    set(
        control,
        Feature::TriggerSource,
        FeatureValue::Enumeration(source.into()),
    )?;
    set(
        control,
        Feature::ExposureTime,
        FeatureValue::Float(settings.exposure_us),
    )?;
    set(
        control,
        Feature::Gain,
        FeatureValue::Float(settings.gain_db),
    )?;
    let get =
        |control: &mut C, f: Feature| control.feature(f).map_err(|e| format!("reading {f}: {e}"));
    let width = integer(get(control, Feature::Width)?).ok_or("Width is not an integer")?;
    let height = integer(get(control, Feature::Height)?).ok_or("Height is not an integer")?;
    let pf_name =
        enumeration(get(control, Feature::PixelFormat)?).ok_or("PixelFormat is not an enum")?;
    let pixel_format = PixelFormat::from_name(&pf_name)
        .ok_or_else(|| format!("PixelFormat `{pf_name}` is not one lightstage records"))?;
    Ok(Geometry {
        width,
        height,
        pixel_format,
    })
}

/// A USB3 Vision camera (simulated or over rusb).
pub struct U3vRunner<C, S> {
    control: U3vControl<C>,
    stream: U3vStream<S>,
}

impl<C, S> std::fmt::Debug for U3vRunner<C, S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("U3vRunner").finish_non_exhaustive()
    }
}

impl<C: UsbControlPipe, S: UsbStreamPipe> U3vRunner<C, S> {
    /// Bootstraps the camera on `transport`.
    pub fn open<T>(transport: T, buffer_count: usize) -> Result<Self, U3vError>
    where
        T: lightstage_drivers::u3v::UsbTransport<Control = C, Stream = S>,
    {
        let (control, stream) = U3vCamera::open(
            transport,
            U3vConfig {
                buffer_count,
                ..U3vConfig::default()
            },
        )?;
        Ok(Self { control, stream })
    }
}

impl<C: UsbControlPipe + Send, S: UsbStreamPipe + Send> CameraRunner for U3vRunner<C, S> {
    fn arm(&mut self, settings: &CameraSettings) -> Result<Geometry, String> {
        arm_control(&mut self.control, settings)
    }

    fn start(&mut self) -> Result<(), String> {
        self.stream
            .start(&mut self.control)
            .map_err(|e| e.to_string())
    }

    fn next_frame(&mut self, timeout_ms: u32) -> Result<Option<Frame>, String> {
        match self.stream.next_frame(timeout_ms) {
            Ok(frame) => Ok(Some(frame)),
            Err(U3vError::FrameTimeout { .. }) => Ok(None),
            Err(e) => Err(e.to_string()),
        }
    }

    fn requeue(&mut self, frame: Frame) {
        self.stream.requeue(frame);
    }

    fn trigger_software(&mut self) -> Result<(), String> {
        self.control
            .execute(Feature::TriggerSoftware)
            .map_err(|e| e.to_string())
    }

    fn stop(&mut self) -> Result<(), String> {
        self.control
            .execute(Feature::AcquisitionStop)
            .map_err(|e| e.to_string())
    }

    fn stats(&self) -> StreamStats {
        self.stream.stats()
    }
}
