//! A minimal GenApi interpreter: parses a GenICam XML into nodes and reads
//! or writes features by following the XML's own indirections (pValue,
//! pAddress, pIndex, pMax, Converter and SwissKnife formulas) down to
//! register accesses on a [`RegisterPort`].
//!
//! Supported: Integer, IntReg, MaskedIntReg, StructReg/StructEntry, Float,
//! FloatReg, StringReg, Converter, IntConverter, SwissKnife, IntSwissKnife,
//! Enumeration/EnumEntry, Command, Boolean, Port. Anything else is a typed
//! [`GenApiError::UnsupportedNode`].
//!
//! Register reads of nodes marked `<Cachable>WriteThrough</Cachable>` or
//! `WriteAround` are cached (per node and address, so a selector that moves
//! the address misses); a write drops every cached register it overlaps and
//! the nodes that name a written node in `<pInvalidator>`, and WriteThrough
//! keeps the written bytes. Nodes without `<Cachable>` are not cached: the
//! standard's default is WriteThrough, but a volatile register an XML forgot
//! to mark would then read stale. Selectors: `<pSelected>` and the implicit
//! form (a register's `pIndex` is a selector's value), see
//! [`GenApi::selectors_of`].

use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard};

use thiserror::Error;

use super::formula::{self, FormulaError};

#[derive(Debug, Clone, PartialEq, Error)]
pub enum GenApiError {
    #[error("GenICam XML does not parse: {0}")]
    Xml(String),
    #[error("GenICam feature `{name}` is not in the XML")]
    MissingNode { name: String },
    #[error("GenICam node `{name}` is a {kind}, which this interpreter does not support here")]
    UnsupportedNode { name: String, kind: String },
    #[error("GenICam node `{name}`: bad <{element}> value `{value}`")]
    BadValue {
        name: String,
        element: &'static str,
        value: String,
    },
    #[error("GenICam node `{name}`: register length {length} is not 1..=8 (or 4/8 for floats)")]
    BadLength { name: String, length: u64 },
    #[error("GenICam `{name}` = {value} is outside [{min}, {max}]")]
    OutOfRange {
        name: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("GenICam enumeration `{name}` has no entry `{entry}`")]
    UnknownEntry { name: String, entry: String },
    #[error("GenICam enumeration `{name}` reads value {value}, which no entry has")]
    UnknownEnumValue { name: String, value: i64 },
    #[error("GenICam node `{name}` is not writable")]
    NotWritable { name: String },
    #[error("GenICam node references nest deeper than {max} (a cycle at `{name}`?)")]
    TooDeep { name: String, max: usize },
    #[error(transparent)]
    Formula(#[from] FormulaError),
    #[error("GenICam string `{name}` of {len} bytes does not fit its {max}-byte register")]
    StringTooLong { name: String, len: usize, max: u64 },
    #[error("register port: {0}")]
    Port(String),
}

/// Register access for the interpreter (the GVCP READMEM/WRITEMEM client).
pub trait RegisterPort {
    fn read(&mut self, address: u64, buf: &mut [u8]) -> Result<(), String>;
    fn write(&mut self, address: u64, data: &[u8]) -> Result<(), String>;
}

/// A literal or a reference to another node.
#[derive(Debug, Clone, PartialEq)]
enum Val {
    Lit(f64),
    Ref(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Endian {
    Little,
    Big,
}

/// `<Cachable>`: whether register reads may be served from the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cachable {
    NoCache,
    /// A write keeps the written bytes as the cached value.
    WriteThrough,
    /// A write drops the cached value; the next read asks the device.
    WriteAround,
}

#[derive(Debug, Clone, PartialEq)]
struct Reg {
    addresses: Vec<Val>,
    index: Option<(String, Val)>,
    length: u64,
    endian: Endian,
    signed: bool,
    writable: bool,
    cachable: Cachable,
}

/// Longest StringReg accepted (bytes).
const MAX_STRING_LEN: u64 = 64 * 1024;

#[derive(Debug, Clone, PartialEq)]
enum Node {
    Integer {
        value: Val,
        min: Option<Val>,
        max: Option<Val>,
    },
    Float {
        value: Val,
        min: Option<Val>,
        max: Option<Val>,
    },
    IntReg(Reg),
    MaskedIntReg {
        reg: Reg,
        lsb: u32,
        msb: u32,
    },
    FloatReg(Reg),
    StringReg(Reg),
    Converter {
        vars: Vec<(String, String)>,
        to: String,
        from: String,
        value: String,
        integer: bool,
    },
    SwissKnife {
        vars: Vec<(String, String)>,
        formula: String,
        integer: bool,
    },
    Enumeration {
        entries: Vec<(String, i64)>,
        value: Val,
    },
    Command {
        value: String,
        command_value: Val,
    },
    Boolean {
        value: String,
        on: i64,
        off: i64,
    },
    Other(String),
}

const MAX_DEPTH: usize = 32;

/// What the interpreter remembers between accesses.
#[derive(Debug, Clone, Default)]
struct State {
    /// Cached register bytes by node: (address, bytes).
    cache: HashMap<String, (u64, Vec<u8>)>,
    /// Values written to nodes whose value the XML holds (`<Value>`), such
    /// as a selector kept in the node rather than a register.
    values: HashMap<String, f64>,
}

/// A parsed GenICam description, and its register cache.
#[derive(Debug)]
pub struct GenApi {
    nodes: HashMap<String, Node>,
    /// Node -> the nodes whose `<pInvalidator>` names it.
    invalidates: HashMap<String, Vec<String>>,
    /// Feature -> the selectors whose `<pSelected>` names it.
    selected_by: HashMap<String, Vec<String>>,
    state: Mutex<State>,
}

impl Clone for GenApi {
    fn clone(&self) -> Self {
        GenApi {
            nodes: self.nodes.clone(),
            invalidates: self.invalidates.clone(),
            selected_by: self.selected_by.clone(),
            state: Mutex::new(self.state().clone()),
        }
    }
}

fn child_text<'a>(n: roxmltree::Node<'a, 'a>, tag: &str) -> Option<&'a str> {
    n.children()
        .find(|c| c.is_element() && c.tag_name().name() == tag)
        .and_then(|c| c.text())
        .map(str::trim)
}

fn parse_num(name: &str, element: &'static str, s: &str) -> Result<f64, GenApiError> {
    let t = s.trim();
    let parsed = if let Some(h) = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        u64::from_str_radix(h, 16).ok().map(|v| v as i64 as f64)
    } else if let Some(h) = t.strip_prefix("-0x") {
        i64::from_str_radix(h, 16).ok().map(|v| -(v as f64))
    } else {
        t.parse::<f64>().ok()
    };
    parsed.ok_or_else(|| GenApiError::BadValue {
        name: name.into(),
        element,
        value: s.into(),
    })
}

fn val(
    n: roxmltree::Node<'_, '_>,
    name: &str,
    lit: &'static str,
    ptr: &str,
) -> Result<Option<Val>, GenApiError> {
    if let Some(p) = child_text(n, ptr) {
        return Ok(Some(Val::Ref(p.into())));
    }
    match child_text(n, lit) {
        Some(t) => Ok(Some(Val::Lit(parse_num(name, lit, t)?))),
        None => Ok(None),
    }
}

fn vars(n: roxmltree::Node<'_, '_>) -> Vec<(String, String)> {
    n.children()
        .filter(|c| c.is_element() && c.tag_name().name() == "pVariable")
        .filter_map(|c| {
            Some((
                c.attribute("Name")?.to_string(),
                c.text()?.trim().to_string(),
            ))
        })
        .collect()
}

fn required<'a>(
    n: roxmltree::Node<'a, 'a>,
    name: &str,
    tag: &'static str,
) -> Result<&'a str, GenApiError> {
    child_text(n, tag).ok_or_else(|| GenApiError::BadValue {
        name: name.into(),
        element: tag,
        value: "(missing)".into(),
    })
}

/// `pValue`-style children named `tag`, in document order.
fn refs(n: roxmltree::Node<'_, '_>, tag: &str) -> Vec<String> {
    n.children()
        .filter(|c| c.is_element() && c.tag_name().name() == tag)
        .filter_map(|c| c.text())
        .map(|t| t.trim().to_string())
        .collect()
}

fn parse_reg(n: roxmltree::Node<'_, '_>, name: &str, max_len: u64) -> Result<Reg, GenApiError> {
    let mut addresses = Vec::new();
    let mut index = None;
    for c in n.children().filter(|c| c.is_element()) {
        let text = c.text().unwrap_or("").trim();
        match c.tag_name().name() {
            "Address" => addresses.push(Val::Lit(parse_num(name, "Address", text)?)),
            "pAddress" => addresses.push(Val::Ref(text.into())),
            "pIndex" => {
                let offset = if let Some(p) = c.attribute("pOffset") {
                    Val::Ref(p.into())
                } else {
                    Val::Lit(match c.attribute("Offset") {
                        Some(o) => parse_num(name, "Offset", o)?,
                        None => 1.0,
                    })
                };
                index = Some((text.to_string(), offset));
            }
            _ => {}
        }
    }
    let length = parse_num(name, "Length", child_text(n, "Length").unwrap_or("4"))? as u64;
    if !(1..=max_len).contains(&length) {
        return Err(GenApiError::BadLength {
            name: name.into(),
            length,
        });
    }
    let endian = match child_text(n, "Endianess") {
        Some("BigEndian") => Endian::Big,
        _ => Endian::Little,
    };
    let signed = child_text(n, "Sign") == Some("Signed");
    let writable = !matches!(child_text(n, "AccessMode"), Some("RO"));
    let cachable = match child_text(n, "Cachable") {
        Some("WriteThrough") => Cachable::WriteThrough,
        Some("WriteAround") => Cachable::WriteAround,
        _ => Cachable::NoCache,
    };
    Ok(Reg {
        addresses,
        index,
        length,
        endian,
        signed,
        writable,
        cachable,
    })
}

/// `<Bit>`, or `<LSB>` and `<MSB>`, of a MaskedIntReg or StructEntry.
fn bit_range(n: roxmltree::Node<'_, '_>, name: &str) -> Result<(u32, u32), GenApiError> {
    if let Some(b) = child_text(n, "Bit") {
        let b = parse_num(name, "Bit", b)? as u32;
        return Ok((b, b));
    }
    Ok((
        parse_num(name, "LSB", required(n, name, "LSB")?)? as u32,
        parse_num(name, "MSB", required(n, name, "MSB")?)? as u32,
    ))
}

impl GenApi {
    /// Parses a GenICam XML document.
    pub fn parse(xml: &str) -> Result<GenApi, GenApiError> {
        let doc = roxmltree::Document::parse(xml).map_err(|e| GenApiError::Xml(e.to_string()))?;
        let root = doc.root_element();
        if root.tag_name().name() != "RegisterDescription" {
            return Err(GenApiError::Xml(format!(
                "root element is <{}>, not <RegisterDescription>",
                root.tag_name().name()
            )));
        }
        let mut nodes = HashMap::new();
        let mut invalidates: HashMap<String, Vec<String>> = HashMap::new();
        let mut selected_by: HashMap<String, Vec<String>> = HashMap::new();
        // Nodes may sit inside <Group> elements.
        for n in root.descendants().filter(|n| n.is_element()) {
            let kind = n.tag_name().name();
            // A StructReg has no Name of its own (a Comment), its entries do.
            if kind == "StructReg" {
                // Each entry is a bit field of the one register, as a
                // MaskedIntReg whose own elements override the struct's.
                let base = parse_reg(n, n.attribute("Comment").unwrap_or("StructReg"), 8)?;
                for e in n
                    .children()
                    .filter(|c| c.is_element() && c.tag_name().name() == "StructEntry")
                {
                    let Some(ename) = e.attribute("Name") else {
                        continue;
                    };
                    let mut reg = base.clone();
                    if let Some(sign) = child_text(e, "Sign") {
                        reg.signed = sign == "Signed";
                    }
                    if let Some(mode) = child_text(e, "AccessMode") {
                        reg.writable = mode != "RO";
                    }
                    let (lsb, msb) = bit_range(e, ename)?;
                    nodes.insert(ename.to_string(), Node::MaskedIntReg { reg, lsb, msb });
                }
                continue;
            }
            let Some(name) = n.attribute("Name") else {
                continue;
            };
            if matches!(kind, "EnumEntry" | "pVariable" | "StructEntry") {
                continue;
            }
            for invalidator in refs(n, "pInvalidator") {
                invalidates
                    .entry(invalidator)
                    .or_default()
                    .push(name.into());
            }
            for feature in refs(n, "pSelected") {
                selected_by.entry(feature).or_default().push(name.into());
            }
            let node = match kind {
                "Integer" => Node::Integer {
                    value: val(n, name, "Value", "pValue")?.unwrap_or(Val::Lit(0.0)),
                    min: val(n, name, "Min", "pMin")?,
                    max: val(n, name, "Max", "pMax")?,
                },
                "Float" => Node::Float {
                    value: val(n, name, "Value", "pValue")?.unwrap_or(Val::Lit(0.0)),
                    min: val(n, name, "Min", "pMin")?,
                    max: val(n, name, "Max", "pMax")?,
                },
                "IntReg" => Node::IntReg(parse_reg(n, name, 8)?),
                "MaskedIntReg" => {
                    let reg = parse_reg(n, name, 8)?;
                    let (lsb, msb) = bit_range(n, name)?;
                    Node::MaskedIntReg { reg, lsb, msb }
                }
                "StringReg" => Node::StringReg(parse_reg(n, name, MAX_STRING_LEN)?),
                "FloatReg" => {
                    let reg = parse_reg(n, name, 8)?;
                    if reg.length != 4 && reg.length != 8 {
                        return Err(GenApiError::BadLength {
                            name: name.into(),
                            length: reg.length,
                        });
                    }
                    Node::FloatReg(reg)
                }
                "Converter" | "IntConverter" => Node::Converter {
                    vars: vars(n),
                    to: required(n, name, "FormulaTo")?.into(),
                    from: required(n, name, "FormulaFrom")?.into(),
                    value: required(n, name, "pValue")?.into(),
                    integer: kind == "IntConverter",
                },
                "SwissKnife" | "IntSwissKnife" => Node::SwissKnife {
                    vars: vars(n),
                    formula: required(n, name, "Formula")?.into(),
                    integer: kind == "IntSwissKnife",
                },
                "Enumeration" => {
                    let mut entries = Vec::new();
                    for e in n
                        .children()
                        .filter(|c| c.is_element() && c.tag_name().name() == "EnumEntry")
                    {
                        let ename = e.attribute("Name").unwrap_or("");
                        let v = parse_num(ename, "Value", required(e, ename, "Value")?)?;
                        entries.push((ename.to_string(), v as i64));
                    }
                    Node::Enumeration {
                        entries,
                        value: val(n, name, "Value", "pValue")?.unwrap_or(Val::Lit(0.0)),
                    }
                }
                "Command" => Node::Command {
                    value: required(n, name, "pValue")?.into(),
                    command_value: val(n, name, "CommandValue", "pCommandValue")?
                        .unwrap_or(Val::Lit(1.0)),
                },
                "Boolean" => Node::Boolean {
                    value: required(n, name, "pValue")?.into(),
                    on: child_text(n, "OnValue")
                        .map(|t| parse_num(name, "OnValue", t))
                        .transpose()?
                        .unwrap_or(1.0) as i64,
                    off: child_text(n, "OffValue")
                        .map(|t| parse_num(name, "OffValue", t))
                        .transpose()?
                        .unwrap_or(0.0) as i64,
                },
                other => Node::Other(other.into()),
            };
            nodes.insert(name.to_string(), node);
        }
        Ok(GenApi {
            nodes,
            invalidates,
            selected_by,
            state: Mutex::new(State::default()),
        })
    }

    fn state(&self) -> MutexGuard<'_, State> {
        // Poisoned only if a thread panicked holding it; the maps stay valid.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Forgets every cached register (e.g. after the device was reset or
    /// written behind the interpreter's back).
    pub fn invalidate_cache(&self) {
        self.state().cache.clear();
    }

    /// Drops cached registers overlapping `address .. address + len`.
    pub fn invalidate_range(&self, address: u64, len: u64) {
        let end = address.saturating_add(len);
        self.state()
            .cache
            .retain(|_, (a, bytes)| *a >= end || a.saturating_add(bytes.len() as u64) <= address);
    }

    /// The selectors `feature` sits behind: those whose `<pSelected>` names
    /// it, and those whose value is the `pIndex` of a register the feature
    /// reaches through its `pValue`s (how Aravis's fake camera indexes its
    /// trigger registers by TriggerSelector). Set them before the feature.
    pub fn selectors_of(&self, feature: &str) -> Vec<String> {
        let mut out: Vec<String> = self.selected_by.get(feature).cloned().unwrap_or_default();
        let mut indexes = Vec::new();
        let mut name = feature.to_string();
        for _ in 0..MAX_DEPTH {
            let next = match self.nodes.get(&name) {
                Some(
                    Node::Integer {
                        value: Val::Ref(r), ..
                    }
                    | Node::Float {
                        value: Val::Ref(r), ..
                    }
                    | Node::Enumeration {
                        value: Val::Ref(r), ..
                    },
                ) => r.clone(),
                Some(Node::Boolean { value, .. } | Node::Command { value, .. }) => value.clone(),
                Some(Node::Converter { value, .. }) => value.clone(),
                Some(
                    Node::IntReg(reg)
                    | Node::MaskedIntReg { reg, .. }
                    | Node::FloatReg(reg)
                    | Node::StringReg(reg),
                ) => {
                    if let Some((index, _)) = &reg.index {
                        indexes.push(index.clone());
                    }
                    break;
                }
                _ => break,
            };
            name = next;
        }
        for index in indexes {
            let mut found = false;
            let mut names: Vec<&String> = self.nodes.keys().collect();
            names.sort();
            for n in names {
                if let Some(Node::Enumeration {
                    value: Val::Ref(r), ..
                }) = self.nodes.get(n)
                    && *r == index
                {
                    found = true;
                    if !out.contains(n) {
                        out.push(n.clone());
                    }
                }
            }
            if !found && !out.contains(&index) {
                out.push(index);
            }
        }
        out
    }

    pub fn has(&self, name: &str) -> bool {
        self.nodes.contains_key(name)
    }

    fn node(&self, name: &str) -> Result<&Node, GenApiError> {
        self.nodes
            .get(name)
            .ok_or_else(|| GenApiError::MissingNode { name: name.into() })
    }

    fn unsupported(name: &str, node: &Node) -> GenApiError {
        let kind = match node {
            Node::Other(k) => k.clone(),
            n => format!("{n:?}")
                .split([' ', '(', '{'])
                .next()
                .unwrap_or("?")
                .to_string(),
        };
        GenApiError::UnsupportedNode {
            name: name.into(),
            kind,
        }
    }

    fn check_depth(name: &str, depth: usize) -> Result<(), GenApiError> {
        if depth > MAX_DEPTH {
            return Err(GenApiError::TooDeep {
                name: name.into(),
                max: MAX_DEPTH,
            });
        }
        Ok(())
    }

    fn resolve(&self, port: &mut dyn RegisterPort, v: &Val, d: usize) -> Result<f64, GenApiError> {
        match v {
            Val::Lit(x) => Ok(*x),
            Val::Ref(r) => self.read_at(port, r, d + 1),
        }
    }

    fn address(
        &self,
        port: &mut dyn RegisterPort,
        reg: &Reg,
        d: usize,
    ) -> Result<u64, GenApiError> {
        let mut a = 0f64;
        for v in &reg.addresses {
            a += self.resolve(port, v, d)?;
        }
        if let Some((idx, off)) = &reg.index {
            a += self.read_at(port, idx, d + 1)? * self.resolve(port, off, d)?;
        }
        Ok(a as u64)
    }

    /// The register's bytes, from the cache when the node is cachable and
    /// was read or written at this address since the last invalidation.
    fn read_bytes(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        reg: &Reg,
        d: usize,
    ) -> Result<(u64, Vec<u8>), GenApiError> {
        let addr = self.address(port, reg, d)?;
        if reg.cachable != Cachable::NoCache
            && let Some((a, bytes)) = self.state().cache.get(name)
            && *a == addr
            && bytes.len() as u64 == reg.length
        {
            return Ok((addr, bytes.clone()));
        }
        let mut buf = vec![0u8; reg.length as usize];
        port.read(addr, &mut buf).map_err(GenApiError::Port)?;
        if reg.cachable != Cachable::NoCache {
            self.state().cache.insert(name.into(), (addr, buf.clone()));
        }
        Ok((addr, buf))
    }

    /// Writes the register, dropping every cached register it overlaps
    /// (fields of one register, aliases) first; WriteThrough then caches
    /// what was written.
    fn write_bytes(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        reg: &Reg,
        bytes: &[u8],
        d: usize,
    ) -> Result<(), GenApiError> {
        let addr = self.address(port, reg, d)?;
        self.invalidate_range(addr, bytes.len() as u64);
        port.write(addr, bytes).map_err(GenApiError::Port)?;
        if reg.cachable == Cachable::WriteThrough {
            self.state()
                .cache
                .insert(name.into(), (addr, bytes.to_vec()));
        }
        Ok(())
    }

    fn read_raw(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        reg: &Reg,
        d: usize,
    ) -> Result<u64, GenApiError> {
        let (_, buf) = self.read_bytes(port, name, reg, d)?;
        let len = buf.len();
        let mut v = 0u64;
        for i in 0..len {
            let b = match reg.endian {
                Endian::Big => buf[i],
                Endian::Little => buf[len - 1 - i],
            };
            v = (v << 8) | u64::from(b);
        }
        Ok(v)
    }

    fn write_raw(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        reg: &Reg,
        v: u64,
        d: usize,
    ) -> Result<(), GenApiError> {
        let len = reg.length as usize;
        let mut buf = [0u8; 8];
        for i in 0..len {
            let b = (v >> (8 * (len - 1 - i))) as u8;
            match reg.endian {
                Endian::Big => buf[i] = b,
                Endian::Little => buf[len - 1 - i] = b,
            }
        }
        self.write_bytes(port, name, reg, &buf[..len], d)
    }

    /// Drops the cache of every node whose `<pInvalidator>` names `name`.
    fn invalidate_dependents(&self, name: &str) {
        if let Some(dependents) = self.invalidates.get(name) {
            let mut state = self.state();
            for n in dependents {
                state.cache.remove(n);
            }
        }
    }

    fn sign_extend(v: u64, bits: u32, signed: bool) -> f64 {
        if signed && bits < 64 && bits > 0 && v >> (bits - 1) & 1 == 1 {
            (v as i64 - (1i64 << bits)) as f64
        } else if signed && bits == 64 {
            v as i64 as f64
        } else {
            v as f64
        }
    }

    /// Bit positions in value order (bit 0 = least significant). GenICam
    /// numbers big-endian register bits from the most significant end.
    /// The field's lowest value bit and mask; bit numbers outside the
    /// register are a [`GenApiError::BadValue`].
    fn field(name: &str, reg: &Reg, lsb: u32, msb: u32) -> Result<(u32, u64), GenApiError> {
        let top = (reg.length * 8) as u32 - 1;
        let (lo, hi) = match reg.endian {
            Endian::Big => (top.checked_sub(lsb), top.checked_sub(msb)),
            Endian::Little => (Some(lsb), Some(msb)),
        };
        match (lo, hi) {
            (Some(lo), Some(hi)) if lo <= hi && hi <= top => {
                let bits = hi - lo + 1;
                let mask = if bits >= 64 {
                    u64::MAX
                } else {
                    (1u64 << bits) - 1
                };
                Ok((lo, mask))
            }
            _ => Err(GenApiError::BadValue {
                name: name.into(),
                element: "LSB/MSB",
                value: format!("{lsb}..{msb} in a {}-byte register", reg.length),
            }),
        }
    }

    fn eval_vars(
        &self,
        port: &mut dyn RegisterPort,
        vars: &[(String, String)],
        extra: &[(&str, f64)],
        formula: &str,
        integer: bool,
        d: usize,
    ) -> Result<f64, GenApiError> {
        let mut values: Vec<(&str, f64)> = extra.to_vec();
        for (var, node) in vars {
            // Only variables the formula mentions are read from the device.
            if formula.contains(var.as_str()) {
                values.push((var, self.read_at(port, node, d + 1)?));
            }
        }
        Ok(formula::evaluate(formula, integer, &mut |n| {
            values.iter().find(|(k, _)| *k == n).map(|(_, v)| *v)
        })?)
    }

    fn read_at(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        d: usize,
    ) -> Result<f64, GenApiError> {
        Self::check_depth(name, d)?;
        let node = self.node(name)?;
        match node {
            Node::Integer { value, .. }
            | Node::Float { value, .. }
            | Node::Enumeration { value, .. } => {
                if let Val::Lit(_) = value
                    && let Some(v) = self.state().values.get(name)
                {
                    return Ok(*v);
                }
                self.resolve(port, value, d)
            }
            Node::IntReg(reg) => {
                let raw = self.read_raw(port, name, reg, d)?;
                Ok(Self::sign_extend(raw, (reg.length * 8) as u32, reg.signed))
            }
            Node::MaskedIntReg { reg, lsb, msb } => {
                let (lo, mask) = Self::field(name, reg, *lsb, *msb)?;
                let raw = self.read_raw(port, name, reg, d)?;
                Ok(Self::sign_extend(
                    (raw >> lo) & mask,
                    mask.count_ones(),
                    reg.signed,
                ))
            }
            Node::FloatReg(reg) => {
                let raw = self.read_raw(port, name, reg, d)?;
                Ok(if reg.length == 4 {
                    f64::from(f32::from_bits(raw as u32))
                } else {
                    f64::from_bits(raw)
                })
            }
            Node::Converter {
                vars,
                from,
                value,
                integer,
                ..
            } => {
                let to = self.read_at(port, value, d + 1)?;
                self.eval_vars(port, vars, &[("TO", to)], from, *integer, d)
            }
            Node::SwissKnife {
                vars,
                formula,
                integer,
            } => self.eval_vars(port, vars, &[], formula, *integer, d),
            Node::Boolean { value, on, .. } => {
                Ok(if self.read_at(port, value, d + 1)? as i64 == *on {
                    1.0
                } else {
                    0.0
                })
            }
            other => Err(Self::unsupported(name, other)),
        }
    }

    /// Writes `name` (and down its chain), then drops the caches its
    /// `<pInvalidator>` dependents hold.
    fn write_at(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        v: f64,
        d: usize,
    ) -> Result<(), GenApiError> {
        let written = self.write_node(port, name, v, d);
        self.invalidate_dependents(name);
        written
    }

    fn write_node(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        v: f64,
        d: usize,
    ) -> Result<(), GenApiError> {
        Self::check_depth(name, d)?;
        let node = self.node(name)?;
        match node {
            Node::Integer { value, min, max } | Node::Float { value, min, max } => {
                let lo = min.as_ref().map(|m| self.resolve(port, m, d)).transpose()?;
                let hi = max.as_ref().map(|m| self.resolve(port, m, d)).transpose()?;
                let (lo, hi) = (lo.unwrap_or(f64::MIN), hi.unwrap_or(f64::MAX));
                if v < lo || v > hi {
                    return Err(GenApiError::OutOfRange {
                        name: name.into(),
                        value: v,
                        min: lo,
                        max: hi,
                    });
                }
                match value {
                    Val::Ref(r) => self.write_at(port, r, v, d + 1),
                    Val::Lit(_) => self.store_value(name, v),
                }
            }
            Node::Enumeration { value, .. } => match value {
                Val::Ref(r) => self.write_at(port, r, v, d + 1),
                Val::Lit(_) => self.store_value(name, v),
            },
            Node::IntReg(reg) => {
                if !reg.writable {
                    return Err(GenApiError::NotWritable { name: name.into() });
                }
                self.write_raw(port, name, reg, v as i64 as u64, d)
            }
            Node::MaskedIntReg { reg, lsb, msb } => {
                if !reg.writable {
                    return Err(GenApiError::NotWritable { name: name.into() });
                }
                let (lo, mask) = Self::field(name, reg, *lsb, *msb)?;
                let raw = self.read_raw(port, name, reg, d)?;
                let new = (raw & !(mask << lo)) | (((v as i64 as u64) & mask) << lo);
                self.write_raw(port, name, reg, new, d)
            }
            Node::FloatReg(reg) => {
                if !reg.writable {
                    return Err(GenApiError::NotWritable { name: name.into() });
                }
                let raw = if reg.length == 4 {
                    u64::from((v as f32).to_bits())
                } else {
                    v.to_bits()
                };
                self.write_raw(port, name, reg, raw, d)
            }
            Node::Converter {
                vars,
                to,
                value,
                integer,
                ..
            } => {
                let raw = self.eval_vars(port, vars, &[("FROM", v)], to, *integer, d)?;
                self.write_at(port, value, raw, d + 1)
            }
            Node::Boolean { value, on, off } => {
                let raw = if v != 0.0 { *on } else { *off };
                self.write_at(port, value, raw as f64, d + 1)
            }
            other => Err(Self::unsupported(name, other)),
        }
    }

    /// A node whose value is in the XML (`<Value>`) holds what is written
    /// to it, host side: such a selector only steers other nodes' pIndex.
    fn store_value(&self, name: &str, v: f64) -> Result<(), GenApiError> {
        self.state().values.insert(name.into(), v);
        Ok(())
    }

    /// Reads a numeric feature (Integer, Float, registers, formulas).
    pub fn read_number(&self, port: &mut dyn RegisterPort, name: &str) -> Result<f64, GenApiError> {
        self.read_at(port, name, 0)
    }

    /// Reads an integer feature.
    pub fn read_integer(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
    ) -> Result<i64, GenApiError> {
        Ok(self.read_at(port, name, 0)?.round() as i64)
    }

    /// Writes a numeric feature, checking its Min/Max.
    pub fn write_number(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        v: f64,
    ) -> Result<(), GenApiError> {
        self.write_at(port, name, v, 0)
    }

    /// Whether `name` is a Float-typed feature (else integer-like).
    pub fn is_float(&self, name: &str) -> bool {
        matches!(
            self.nodes.get(name),
            Some(Node::Float { .. } | Node::FloatReg(_) | Node::Converter { integer: false, .. })
                | Some(Node::SwissKnife { integer: false, .. })
        )
    }

    pub fn is_enumeration(&self, name: &str) -> bool {
        matches!(self.nodes.get(name), Some(Node::Enumeration { .. }))
    }

    /// Reads an enumeration's current entry name.
    pub fn read_enum(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
    ) -> Result<String, GenApiError> {
        let Node::Enumeration { entries, .. } = self.node(name)? else {
            return Err(Self::unsupported(name, self.node(name)?));
        };
        let v = self.read_at(port, name, 0)? as i64;
        entries
            .iter()
            .find(|(_, e)| *e == v)
            .map(|(n, _)| n.clone())
            .ok_or(GenApiError::UnknownEnumValue {
                name: name.into(),
                value: v,
            })
    }

    /// The value of an enumeration entry.
    pub fn enum_value(&self, name: &str, entry: &str) -> Result<i64, GenApiError> {
        let Node::Enumeration { entries, .. } = self.node(name)? else {
            return Err(Self::unsupported(name, self.node(name)?));
        };
        entries
            .iter()
            .find(|(n, _)| n == entry)
            .map(|(_, v)| *v)
            .ok_or_else(|| GenApiError::UnknownEntry {
                name: name.into(),
                entry: entry.into(),
            })
    }

    /// Writes an enumeration by entry name.
    pub fn write_enum(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        entry: &str,
    ) -> Result<(), GenApiError> {
        let v = self.enum_value(name, entry)?;
        self.write_at(port, name, v as f64, 0)
    }

    pub fn is_string(&self, name: &str) -> bool {
        matches!(self.nodes.get(name), Some(Node::StringReg(_)))
    }

    /// Reads a StringReg: its bytes up to the first NUL (invalid UTF-8 is
    /// replaced, not an error: device strings are display text).
    pub fn read_string(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
    ) -> Result<String, GenApiError> {
        let node = self.node(name)?;
        let Node::StringReg(reg) = node else {
            return Err(Self::unsupported(name, node));
        };
        let (_, bytes) = self.read_bytes(port, name, reg, 0)?;
        let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
        Ok(String::from_utf8_lossy(&bytes[..end]).into_owned())
    }

    /// Writes a StringReg, NUL-padded to the register's length (a string of
    /// exactly that length has no NUL, as GenICam allows).
    pub fn write_string(
        &self,
        port: &mut dyn RegisterPort,
        name: &str,
        value: &str,
    ) -> Result<(), GenApiError> {
        let node = self.node(name)?;
        let Node::StringReg(reg) = node else {
            return Err(Self::unsupported(name, node));
        };
        if !reg.writable {
            return Err(GenApiError::NotWritable { name: name.into() });
        }
        if value.len() as u64 > reg.length {
            return Err(GenApiError::StringTooLong {
                name: name.into(),
                len: value.len(),
                max: reg.length,
            });
        }
        let mut bytes = value.as_bytes().to_vec();
        bytes.resize(reg.length as usize, 0);
        let written = self.write_bytes(port, name, reg, &bytes, 0);
        self.invalidate_dependents(name);
        written
    }

    /// Executes a Command node.
    pub fn execute(&self, port: &mut dyn RegisterPort, name: &str) -> Result<(), GenApiError> {
        let node = self.node(name)?;
        let Node::Command {
            value,
            command_value,
        } = node
        else {
            return Err(Self::unsupported(name, node));
        };
        let v = self.resolve(port, command_value, 0)?;
        self.write_at(port, value, v, 1)
    }
}
