//! A dome's DMX-over-Ethernet outputs as the capture pipeline drives them:
//! each plan step becomes every output's universes, sent by its
//! [`DmxSender`] (changed universes, keep-alive, then a sync packet).
//! These devices latch on the sync packet, not on a trigger line, so a
//! DMX dome is software-timed.

use lightstage_drivers::dmx::backend::UdpTransport;
use lightstage_drivers::dmx::transport::DatagramTransport;
use lightstage_drivers::dmx::{DmxSender, OutputStats, OutputUrl, Patch, Protocol, SentData};
use lightstage_schemas::{DomeCalibration, PlanStep};

use super::CaptureError;

/// The source name every sACN packet carries.
pub const SOURCE_NAME: &str = "lightstage";

/// Every DMX output of a dome, with the patch.
#[derive(Debug)]
pub struct DmxOutputs<T: DatagramTransport = UdpTransport> {
    patch: Patch,
    outputs: Vec<(String, DmxSender<T>)>,
    /// The slots of the frame being shown, reused frame after frame.
    frame: lightstage_drivers::dmx::Frame,
}

fn device(url: &str, message: impl std::fmt::Display) -> CaptureError {
    CaptureError::Device {
        device: url.to_owned(),
        message: message.to_string(),
    }
}

/// A random CID for this process's sACN sources (E1.31: constant for the
/// source's life, unique among sources).
fn new_cid() -> [u8; 16] {
    let mut cid = [0u8; 16];
    let read = std::fs::File::open("/dev/urandom")
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut cid));
    if read.is_err() {
        // No urandom: the clock and pid still tell runs apart.
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        cid[..16].copy_from_slice(&(now ^ u128::from(std::process::id())).to_le_bytes());
    }
    // RFC 4122 version 4, variant 1.
    cid[6] = (cid[6] & 0x0f) | 0x40;
    cid[8] = (cid[8] & 0x3f) | 0x80;
    cid
}

impl DmxOutputs<UdpTransport> {
    /// Opens a UDP socket to every output of `dome`'s `devices.led_outputs`.
    /// Every light of `lights` must be patched.
    pub fn open(dome: &DomeCalibration, lights: &[u32]) -> Result<Self, CaptureError> {
        Self::open_with(dome, lights, |url| {
            UdpTransport::connect(&url.host, url.port).map_err(|e| e.to_string())
        })
    }
}

impl<T: DatagramTransport> DmxOutputs<T> {
    /// [`DmxOutputs::open`] over the transports `connect` makes.
    pub fn open_with(
        dome: &DomeCalibration,
        lights: &[u32],
        mut connect: impl FnMut(&OutputUrl) -> Result<T, String>,
    ) -> Result<Self, CaptureError> {
        let patch = Patch::from_calibration(dome).map_err(|e| CaptureError::Invalid {
            field: "lights[].dmx".into(),
            limit: "slots no other light uses, inside 1..=512".into(),
            message: e.to_string(),
        })?;
        if let Some(id) = lights.iter().find(|l| patch.entry(**l).is_none()) {
            return Err(CaptureError::Invalid {
                field: "lights".into(),
                limit: "lights with `dmx` in the calibration".into(),
                message: format!("light {id} is on no DMX output"),
            });
        }
        let urls = dome
            .devices
            .as_ref()
            .map(|d| d.led_outputs.clone())
            .unwrap_or_default();
        let mut outputs = Vec::new();
        for (k, o) in urls.iter().enumerate() {
            let url = OutputUrl::parse(&o.url).map_err(|e| CaptureError::Invalid {
                field: format!("devices.led_outputs[{k}].url"),
                limit: "sacn://HOST[:PORT] or artnet://HOST[:PORT]".into(),
                message: e.to_string(),
            })?;
            let transport = connect(&url).map_err(|e| device(&o.url, e))?;
            let sync_universe = patch
                .universes()
                .keys()
                .find(|(out, _)| *out == k)
                .map_or(1, |(_, u)| *u);
            let protocol = if url.artnet {
                Protocol::ArtNet
            } else {
                Protocol::Sacn {
                    cid: new_cid(),
                    source_name: SOURCE_NAME.into(),
                    priority: lightstage_drivers::dmx::e131::DEFAULT_PRIORITY,
                    sync_universe,
                }
            };
            outputs.push((o.url.clone(), DmxSender::new(transport, protocol)));
        }
        Ok(Self {
            patch,
            outputs,
            frame: lightstage_drivers::dmx::Frame {
                universes: Default::default(),
            },
        })
    }

    pub fn patch(&self) -> &Patch {
        &self.patch
    }

    /// Sends `step` on every output at `now_ns`; the datagrams sent.
    pub fn show(&mut self, step: &PlanStep, now_ns: u64) -> Result<u64, CaptureError> {
        let lit = step.lights.iter().copied().zip(step.levels.iter().copied());
        self.patch
            .frame_into(lit, &mut self.frame)
            .map_err(|e| CaptureError::Invalid {
                field: "lights".into(),
                limit: "patched lights at levels in [0, 1]".into(),
                message: format!("frame {}: {e}", step.frame),
            })?;
        let mut datagrams = 0;
        for (k, (url, sender)) in self.outputs.iter_mut().enumerate() {
            let sent = sender
                .send_frame(self.frame.of_output(k), now_ns)
                .map_err(|e| device(url, e))?;
            datagrams += u64::from(sent.data_packets + sent.sync_packets);
        }
        Ok(datagrams)
    }

    /// Every output dark, then (sACN) its streams ended.
    pub fn dark(&mut self) -> Result<(), CaptureError> {
        let mut first = None;
        for (url, sender) in &mut self.outputs {
            if let Err(e) = sender.terminate() {
                first.get_or_insert(device(url, e));
            }
        }
        first.map_or(Ok(()), Err)
    }

    /// Per output index, the data packets its last frame (or [`Self::dark`])
    /// sent, for a packet log.
    pub fn last_frame(&self) -> impl Iterator<Item = (usize, &[SentData])> + '_ {
        self.outputs
            .iter()
            .enumerate()
            .map(|(k, (_, sender))| (k, sender.last_frame()))
    }

    /// Each output's URL and counters.
    pub fn stats(&self) -> Vec<(String, OutputStats)> {
        self.outputs
            .iter()
            .map(|(url, s)| (url.clone(), s.stats()))
            .collect()
    }
}

/// Patches every light of `dome` onto one DMX output at `url` by the
/// default patch (lights in id order, 16 bits, 256 a universe from
/// universe 1 slot 1); the dome then has no sync generator and no buses.
pub fn patch_default(dome: &mut DomeCalibration, url: &str) -> Result<(), CaptureError> {
    use lightstage_drivers::dmx::Bits;
    OutputUrl::parse(url).map_err(|e| CaptureError::Invalid {
        field: "led_output".into(),
        limit: "sacn://HOST[:PORT] or artnet://HOST[:PORT]".into(),
        message: e.to_string(),
    })?;
    let ids: Vec<u32> = dome.lights.iter().map(|l| l.id).collect();
    let patch = Patch::default_for(&ids, 0, 1);
    for light in &mut dome.lights {
        let Some(e) = patch.entry(light.id) else {
            continue;
        };
        light.dmx = Some(lightstage_schemas::LightDmx {
            output: 0,
            universe: e.universe,
            slot: e.slot,
            bits: if e.bits == Bits::Eight { 8 } else { 16 },
            gamma: None,
        });
    }
    dome.devices = Some(lightstage_schemas::DomeDevices {
        sync: None,
        led_buses: Default::default(),
        led_outputs: vec![lightstage_schemas::LedOutput {
            url: url.to_owned(),
            max_refresh_hz: lightstage_schemas::DEFAULT_MAX_REFRESH_HZ,
        }],
        nodes: Default::default(),
    });
    dome.schema_version = dome.schema_version.max(3);
    dome.validate().map_err(|e| CaptureError::Invalid {
        field: e.field.clone(),
        limit: e.expected.clone(),
        message: e.to_string(),
    })
}
