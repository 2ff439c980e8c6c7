//! Which DMX slots drive which light, and a frame's universes from the
//! lit lights. Pure: no I/O.

use std::collections::BTreeMap;

/// A light's resolution on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bits {
    /// One slot: `round(level × 255)`.
    Eight,
    /// Two slots, coarse then fine: `round(level × 65535)`.
    Sixteen,
}

impl Bits {
    pub fn slots(self) -> u16 {
        match self {
            Bits::Eight => 1,
            Bits::Sixteen => 2,
        }
    }
}

/// One light's place: an output (index into the dome's outputs), a
/// universe and its first slot (1-based, as fixtures are addressed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchEntry {
    pub light: u32,
    pub output: usize,
    pub universe: u16,
    pub slot: u16,
    pub bits: Bits,
    /// The slot value is `round(level^gamma × full scale)` (1: linear).
    pub gamma: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatchError {
    #[error("light {light}: slot {slot} with {width} slots ends past 512")]
    SlotRange { light: u32, slot: u16, width: u16 },
    #[error("lights {a} and {b} overlap in universe {universe} of output {output}")]
    Overlap {
        a: u32,
        b: u32,
        output: usize,
        universe: u16,
    },
    #[error("light {0} is patched twice")]
    Duplicate(u32),
    #[error("light {0} is lit but not patched")]
    Unpatched(u32),
    #[error("light {light}: level {level} is outside [0, 1]")]
    Level { light: u32, level: f32 },
}

/// The patch of every light on DMX outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct Patch {
    /// By light id.
    entries: BTreeMap<u32, PatchEntry>,
    /// Slots each (output, universe) carries: its highest patched slot,
    /// rounded up to an even count (Art-Net's rule; harmless for sACN).
    lengths: BTreeMap<(usize, u16), u16>,
}

/// Lights a universe holds in the default patch: two slots each.
pub const DEFAULT_LIGHTS_PER_UNIVERSE: u32 = 256;

impl Patch {
    /// Checks slot ranges, duplicates and overlaps.
    pub fn new(entries: impl IntoIterator<Item = PatchEntry>) -> Result<Self, PatchError> {
        let mut by_light = BTreeMap::new();
        let mut used: BTreeMap<(usize, u16, u16), u32> = BTreeMap::new();
        let mut lengths: BTreeMap<(usize, u16), u16> = BTreeMap::new();
        for e in entries {
            let width = e.bits.slots();
            let last = u32::from(e.slot) + u32::from(width) - 1;
            if e.slot == 0 || last > 512 {
                return Err(PatchError::SlotRange {
                    light: e.light,
                    slot: e.slot,
                    width,
                });
            }
            for s in e.slot..=last as u16 {
                if let Some(other) = used.insert((e.output, e.universe, s), e.light) {
                    return Err(PatchError::Overlap {
                        a: other,
                        b: e.light,
                        output: e.output,
                        universe: e.universe,
                    });
                }
            }
            let len = lengths.entry((e.output, e.universe)).or_insert(0);
            *len = (*len).max((last as u16).next_multiple_of(2));
            if by_light.insert(e.light, e).is_some() {
                return Err(PatchError::Duplicate(e.light));
            }
        }
        Ok(Self {
            entries: by_light,
            lengths,
        })
    }

    /// The default patch of `lights` on one output: in id order, 16 bits,
    /// 256 lights per universe from `first_universe`, slot 1.
    pub fn default_for(lights: &[u32], output: usize, first_universe: u16) -> Self {
        let mut ids = lights.to_vec();
        ids.sort_unstable();
        let entries = ids.iter().enumerate().map(|(k, light)| {
            let k = k as u32;
            PatchEntry {
                light: *light,
                output,
                universe: first_universe + (k / DEFAULT_LIGHTS_PER_UNIVERSE) as u16,
                slot: (k % DEFAULT_LIGHTS_PER_UNIVERSE * 2 + 1) as u16,
                bits: Bits::Sixteen,
                gamma: 1.0,
            }
        });
        Self::new(entries).expect("the default patch neither overlaps nor overruns")
    }

    /// The patch of every light of `dome` that has `dmx` (the calibration
    /// has validated slots and overlaps; this checks them again).
    pub fn from_calibration(
        dome: &lightstage_schemas::DomeCalibration,
    ) -> Result<Self, PatchError> {
        Self::new(dome.lights.iter().filter_map(|l| {
            let d = l.dmx.as_ref()?;
            Some(PatchEntry {
                light: l.id,
                output: d.output as usize,
                universe: d.universe,
                slot: d.slot,
                bits: if d.bits == 8 {
                    Bits::Eight
                } else {
                    Bits::Sixteen
                },
                gamma: d.gamma.unwrap_or(1.0),
            })
        }))
    }

    pub fn entry(&self, light: u32) -> Option<&PatchEntry> {
        self.entries.get(&light)
    }

    pub fn entries(&self) -> impl Iterator<Item = &PatchEntry> {
        self.entries.values()
    }

    /// Every (output, universe) the patch uses, with its slot count.
    pub fn universes(&self) -> &BTreeMap<(usize, u16), u16> {
        &self.lengths
    }

    /// The slots of every patched universe with `lit` lights at their
    /// levels and every other light at 0.
    pub fn frame(&self, lit: &[(u32, f32)]) -> Result<Frame, PatchError> {
        let mut frame = Frame {
            universes: BTreeMap::new(),
        };
        self.frame_into(lit.iter().copied(), &mut frame)?;
        Ok(frame)
    }

    /// [`Self::frame`] into `frame`, reusing its buffers (the capture path
    /// fills one frame per trigger without allocating).
    pub fn frame_into(
        &self,
        lit: impl IntoIterator<Item = (u32, f32)>,
        frame: &mut Frame,
    ) -> Result<(), PatchError> {
        let same_shape = frame.universes.len() == self.lengths.len()
            && frame
                .universes
                .iter()
                .zip(&self.lengths)
                .all(|((k, d), (l, len))| k == l && d.len() == usize::from(*len));
        if !same_shape {
            frame.universes = self
                .lengths
                .iter()
                .map(|(k, len)| (*k, vec![0u8; usize::from(*len)]))
                .collect();
        } else {
            frame.universes.values_mut().for_each(|d| d.fill(0));
        }
        let universes = &mut frame.universes;
        for (light, level) in lit {
            let (light, level) = (&light, &level);
            let e = self
                .entries
                .get(light)
                .ok_or(PatchError::Unpatched(*light))?;
            if !(0.0..=1.0).contains(level) {
                return Err(PatchError::Level {
                    light: *light,
                    level: *level,
                });
            }
            let data = universes
                .get_mut(&(e.output, e.universe))
                .expect("every entry's universe has a buffer");
            let at = usize::from(e.slot - 1);
            let drive = if e.gamma == 1.0 {
                f64::from(*level)
            } else {
                f64::from(*level).powf(e.gamma)
            };
            match e.bits {
                Bits::Eight => data[at] = (drive * 255.0).round() as u8,
                Bits::Sixteen => {
                    let code = (drive * 65535.0).round() as u16;
                    data[at..at + 2].copy_from_slice(&code.to_be_bytes());
                }
            }
        }
        Ok(())
    }

    /// The level of `light` in `frame` (the inverse of [`Self::frame`], to
    /// the wire's resolution), for receivers and checks.
    pub fn level_of(&self, light: u32, slots: &[u8]) -> Option<f64> {
        let e = self.entries.get(&light)?;
        let at = usize::from(e.slot - 1);
        let drive = match e.bits {
            Bits::Eight => f64::from(*slots.get(at)?) / 255.0,
            Bits::Sixteen => {
                let pair = slots.get(at..at + 2)?;
                f64::from(u16::from_be_bytes([pair[0], pair[1]])) / 65535.0
            }
        };
        Some(if e.gamma == 1.0 {
            drive
        } else {
            drive.powf(1.0 / e.gamma)
        })
    }
}

/// One frame's slots, per (output, universe).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub universes: BTreeMap<(usize, u16), Vec<u8>>,
}

impl Frame {
    /// The universes of `output`, in universe order.
    pub fn of_output(&self, output: usize) -> impl Iterator<Item = (u16, &[u8])> {
        self.universes
            .range((output, 0)..=(output, u16::MAX))
            .map(|((_, u), d)| (*u, d.as_slice()))
    }
}
