//! The camera abstraction shared by every camera backend (USB3 Vision now,
//! GigE Vision later).
//!
//! Control and stream are separate: [`CameraControl`] reads and writes
//! registers and named features; [`CameraStream`] hands out [`Frame`]s from
//! a preallocated [`BufferPool`]. The stream fills a free buffer, moves it
//! into a `Frame`, and the consumer gives it back with
//! [`CameraStream::requeue`]; buffers are moved, never allocated per frame.

use std::collections::VecDeque;
use std::fmt;

/// A PFNC pixel format code (the value U3V and GigE Vision leaders carry).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PixelFormat(pub u32);

impl PixelFormat {
    pub const MONO8: PixelFormat = PixelFormat(0x0108_0001);
    pub const MONO16: PixelFormat = PixelFormat(0x0110_0007);
    pub const BAYER_GR8: PixelFormat = PixelFormat(0x0108_0008);
    pub const BAYER_RG8: PixelFormat = PixelFormat(0x0108_0009);
    pub const BAYER_GB8: PixelFormat = PixelFormat(0x0108_000A);
    pub const BAYER_BG8: PixelFormat = PixelFormat(0x0108_000B);

    /// Bits per pixel, from PFNC bits 16..24.
    pub fn bits_per_pixel(self) -> u32 {
        (self.0 >> 16) & 0xFF
    }

    /// Bytes of a packed `width` x `height` image.
    pub fn image_len(self, width: u32, height: u32) -> u64 {
        // In u128: width and height come from device data and may be absurd.
        let bits = u128::from(width) * u128::from(height) * u128::from(self.bits_per_pixel());
        u64::try_from(bits.div_ceil(8)).unwrap_or(u64::MAX)
    }

    pub fn name(self) -> Option<&'static str> {
        Some(match self {
            Self::MONO8 => "Mono8",
            Self::MONO16 => "Mono16",
            Self::BAYER_GR8 => "BayerGR8",
            Self::BAYER_RG8 => "BayerRG8",
            Self::BAYER_GB8 => "BayerGB8",
            Self::BAYER_BG8 => "BayerBG8",
            _ => return None,
        })
    }

    /// The format a PFNC name stands for, among those [`PixelFormat::name`] knows.
    pub fn from_name(name: &str) -> Option<PixelFormat> {
        [
            Self::MONO8,
            Self::MONO16,
            Self::BAYER_GR8,
            Self::BAYER_RG8,
            Self::BAYER_GB8,
            Self::BAYER_BG8,
        ]
        .into_iter()
        .find(|f| f.name() == Some(name))
    }
}

/// What happened to a frame's data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameStatus {
    /// Every expected byte arrived and the device reported success.
    Complete,
    /// Fewer bytes arrived than the device said it sent or the image needs.
    MissingData {
        expected_bytes: u64,
        received_bytes: u64,
    },
    /// A new block's leader arrived before this block's trailer.
    Interrupted,
    /// More data arrived than the buffer holds; the excess was dropped.
    BufferOverflow { buffer_bytes: u64 },
    /// The device discarded data (U3V trailer status 0xA100).
    DataDiscarded,
    /// The device's buffer overran (U3V trailer status 0xA101).
    DataOverrun,
    /// Another non-success status code from the device.
    DeviceStatus { code: u16 },
    /// The trailer's block id differs from the leader's.
    BlockIdMismatch { leader: u64, trailer: u64 },
}

impl FrameStatus {
    pub fn is_complete(self) -> bool {
        self == FrameStatus::Complete
    }
}

/// One frame, holding its pool buffer until it is requeued.
pub struct Frame {
    pub block_id: u64,
    /// Device clock ticks at exposure (the leader's timestamp).
    pub device_timestamp: u64,
    /// The device's trigger counter, when it reports one (e.g. in chunk data).
    pub trigger_counter: Option<u64>,
    pub status: FrameStatus,
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
    /// Bytes of valid payload in `buffer` (image plus any chunk data).
    pub payload_len: usize,
    /// Bytes of the image at the start of the payload.
    pub image_len: usize,
    buffer: Vec<u8>,
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Frame")
            .field("block_id", &self.block_id)
            .field("device_timestamp", &self.device_timestamp)
            .field("trigger_counter", &self.trigger_counter)
            .field("status", &self.status)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("pixel_format", &self.pixel_format)
            .field("payload_len", &self.payload_len)
            .finish_non_exhaustive()
    }
}

impl Frame {
    /// A frame in `buffer`, everything else zero; the backend fills it in.
    pub fn new(buffer: Vec<u8>) -> Frame {
        Frame {
            block_id: 0,
            device_timestamp: 0,
            trigger_counter: None,
            status: FrameStatus::Complete,
            width: 0,
            height: 0,
            pixel_format: PixelFormat(0),
            payload_len: 0,
            image_len: 0,
            buffer,
        }
    }

    /// The valid payload (image and chunks).
    pub fn payload(&self) -> &[u8] {
        &self.buffer[..self.payload_len.min(self.buffer.len())]
    }

    /// The image bytes (possibly short when the frame is incomplete).
    pub fn image(&self) -> &[u8] {
        let p = self.payload();
        &p[..self.image_len.min(p.len())]
    }

    /// The whole pool buffer, for the backend to fill.
    pub fn buffer_mut(&mut self) -> &mut [u8] {
        &mut self.buffer
    }

    /// Gives the buffer back (for the pool).
    pub fn into_buffer(self) -> Vec<u8> {
        self.buffer
    }
}

/// Preallocated buffers and the queue of free ones.
#[derive(Debug)]
pub struct BufferPool {
    free: VecDeque<Vec<u8>>,
    buffer_len: usize,
    count: usize,
}

impl BufferPool {
    /// `count` buffers of `buffer_len` bytes, allocated now.
    pub fn new(count: usize, buffer_len: usize) -> BufferPool {
        let mut free = VecDeque::with_capacity(count);
        for _ in 0..count {
            free.push_back(vec![0u8; buffer_len]);
        }
        BufferPool {
            free,
            buffer_len,
            count,
        }
    }

    /// A free buffer, or `None` (an underrun) when the consumer holds all.
    /// The most recently given back first: its lines are the likeliest
    /// still in cache, which a receive into it then writes faster.
    pub fn take(&mut self) -> Option<Vec<u8>> {
        self.free.pop_back()
    }

    /// Returns a buffer; one of the wrong size (not from this pool) is
    /// dropped so the pool never grows or mixes sizes.
    pub fn give_back(&mut self, buffer: Vec<u8>) {
        if buffer.len() == self.buffer_len && self.free.len() < self.count {
            self.free.push_back(buffer);
        }
    }

    pub fn free_count(&self) -> usize {
        self.free.len()
    }
    pub fn buffer_len(&self) -> usize {
        self.buffer_len
    }
    pub fn count(&self) -> usize {
        self.count
    }
}

/// Stream counters, kept by the driver.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Frames delivered complete.
    pub completed: u64,
    /// Frames delivered with any other status.
    pub failed: u64,
    /// Blocks dropped because no free buffer was available.
    pub underruns: u64,
    /// Block ids skipped between consecutive leaders (blocks never seen).
    pub block_id_gaps: u64,
    /// Trigger counter values skipped between consecutive frames.
    pub trigger_counter_gaps: u64,
    /// Waits for a frame that ended with nothing (deadline passed).
    pub timeouts: u64,
    /// Payload bytes received into frames.
    pub bytes: u64,
    /// Transfers that fitted no block (a trailer or data with no leader).
    pub stray_transfers: u64,
}

/// Named features every camera backend understands (SFNC names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Feature {
    Width,
    Height,
    PixelFormat,
    ExposureTime,
    Gain,
    TriggerMode,
    TriggerSource,
    AcquisitionStart,
    AcquisitionStop,
    TriggerSoftware,
}

impl Feature {
    pub const ALL: [Feature; 10] = [
        Feature::Width,
        Feature::Height,
        Feature::PixelFormat,
        Feature::ExposureTime,
        Feature::Gain,
        Feature::TriggerMode,
        Feature::TriggerSource,
        Feature::AcquisitionStart,
        Feature::AcquisitionStop,
        Feature::TriggerSoftware,
    ];

    /// The SFNC name.
    pub fn name(self) -> &'static str {
        match self {
            Feature::Width => "Width",
            Feature::Height => "Height",
            Feature::PixelFormat => "PixelFormat",
            Feature::ExposureTime => "ExposureTime",
            Feature::Gain => "Gain",
            Feature::TriggerMode => "TriggerMode",
            Feature::TriggerSource => "TriggerSource",
            Feature::AcquisitionStart => "AcquisitionStart",
            Feature::AcquisitionStop => "AcquisitionStop",
            Feature::TriggerSoftware => "TriggerSoftware",
        }
    }

    pub fn from_name(name: &str) -> Option<Feature> {
        Feature::ALL.into_iter().find(|f| f.name() == name)
    }
}

impl fmt::Display for Feature {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A feature's value, typed as GenICam types them.
#[derive(Debug, Clone, PartialEq)]
pub enum FeatureValue {
    Integer(i64),
    /// ExposureTime is in microseconds and Gain in dB, as SFNC defines them.
    Float(f64),
    /// An enumeration entry by name (e.g. `"BayerRG8"`, `"On"`, `"Line0"`).
    Enumeration(String),
}

/// Register and feature access, separate from the stream.
pub trait CameraControl {
    type Error: std::error::Error + Send + Sync + 'static;

    fn read_register(&mut self, address: u64, buf: &mut [u8]) -> Result<(), Self::Error>;
    fn write_register(&mut self, address: u64, data: &[u8]) -> Result<(), Self::Error>;
    fn feature(&mut self, feature: Feature) -> Result<FeatureValue, Self::Error>;
    fn set_feature(&mut self, feature: Feature, value: FeatureValue) -> Result<(), Self::Error>;
    /// Runs a command feature (AcquisitionStart, AcquisitionStop, TriggerSoftware).
    fn execute(&mut self, feature: Feature) -> Result<(), Self::Error>;
}

/// The frame stream, fed from a preallocated pool.
pub trait CameraStream {
    type Error: std::error::Error + Send + Sync + 'static;

    /// The next filled frame, waiting at most `timeout_ms`.
    fn next_frame(&mut self, timeout_ms: u32) -> Result<Frame, Self::Error>;
    /// Gives a frame's buffer back to the free queue.
    fn requeue(&mut self, frame: Frame);
    fn stats(&self) -> StreamStats;
}
