//! The GenApi interpreter on hand-written XML over an in-memory port, the
//! first-URL parser and zipped XML: indirections, bit fields, formulas and
//! typed errors.

use lightstage_drivers::gige::genapi::{GenApi, GenApiError, RegisterPort};
use lightstage_drivers::gige::xml_url::{self, XmlUrlError};

struct Memory(Vec<u8>);

impl RegisterPort for Memory {
    fn read(&mut self, address: u64, buf: &mut [u8]) -> Result<(), String> {
        let a = address as usize;
        let src = self
            .0
            .get(a..a + buf.len())
            .ok_or(format!("read at 0x{address:x} out of range"))?;
        buf.copy_from_slice(src);
        Ok(())
    }
    fn write(&mut self, address: u64, data: &[u8]) -> Result<(), String> {
        let a = address as usize;
        self.0
            .get_mut(a..a + data.len())
            .ok_or(format!("write at 0x{address:x} out of range"))?
            .copy_from_slice(data);
        Ok(())
    }
}

const XML: &str = r#"<?xml version="1.0"?>
<RegisterDescription xmlns="http://www.genicam.org/GenApi/Version_1_1">
  <Integer Name="Width"><pValue>WidthReg</pValue><Min>8</Min><pMax>MaxW</pMax></Integer>
  <IntReg Name="WidthReg"><Address>0x10</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Sign>Unsigned</Sign><Endianess>BigEndian</Endianess></IntReg>
  <Integer Name="MaxW"><Value>1024</Value></Integer>
  <IntReg Name="Le16"><Address>0x20</Address><Length>2</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Sign>Signed</Sign><Endianess>LittleEndian</Endianess></IntReg>
  <Group Comment="nodes inside a group are found too">
    <MaskedIntReg Name="ModeBit"><Address>0x30</Address><Length>4</Length><AccessMode>RW</AccessMode>
      <pPort>Device</pPort><Bit>31</Bit><Endianess>BigEndian</Endianess></MaskedIntReg>
  </Group>
  <MaskedIntReg Name="SourceField"><Address>0x30</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><LSB>23</LSB><MSB>16</MSB><Endianess>BigEndian</Endianess></MaskedIntReg>
  <Enumeration Name="Mode"><EnumEntry Name="Off"><Value>0</Value></EnumEntry>
    <EnumEntry Name="On"><Value>1</Value></EnumEntry><pValue>ModeBit</pValue></Enumeration>
  <Enumeration Name="Source"><EnumEntry Name="Line0"><Value>0</Value></EnumEntry>
    <EnumEntry Name="Software"><Value>1</Value></EnumEntry><pValue>SourceField</pValue></Enumeration>
  <Float Name="Rate"><pValue>RateConv</pValue><Min>1</Min><Max>1000</Max></Float>
  <Converter Name="RateConv"><pVariable Name="K">Scale</pVariable>
    <FormulaTo>FROM * K</FormulaTo><FormulaFrom>TO / K</FormulaFrom><pValue>RateReg</pValue></Converter>
  <Integer Name="Scale"><Value>1000</Value></Integer>
  <IntReg Name="RateReg"><Address>0x40</Address><Length>4</Length><pPort>Device</pPort>
    <Endianess>BigEndian</Endianess></IntReg>
  <FloatReg Name="Exposure"><Address>0x48</Address><Length>8</Length><pPort>Device</pPort>
    <Endianess>BigEndian</Endianess></FloatReg>
  <IntSwissKnife Name="Payload"><pVariable Name="W">Width</pVariable>
    <Formula>W * 2 + (W &gt; 100 ? 1 : 0)</Formula></IntSwissKnife>
  <IntReg Name="Table"><Address>0x50</Address><pIndex Offset="4">Selector</pIndex><Length>4</Length>
    <pPort>Device</pPort><Endianess>BigEndian</Endianess></IntReg>
  <Integer Name="Selector"><pValue>SelectorReg</pValue></Integer>
  <IntReg Name="SelectorReg"><Address>0x60</Address><Length>4</Length><pPort>Device</pPort>
    <Endianess>BigEndian</Endianess></IntReg>
  <IntReg Name="ReadOnly"><Address>0x64</Address><Length>4</Length><AccessMode>RO</AccessMode>
    <pPort>Device</pPort></IntReg>
  <Command Name="Start"><pValue>StartReg</pValue><CommandValue>7</CommandValue></Command>
  <IntReg Name="StartReg"><Address>0x68</Address><Length>4</Length><pPort>Device</pPort>
    <Endianess>BigEndian</Endianess></IntReg>
  <Integer Name="Loop"><pValue>Loop</pValue></Integer>
  <StringReg Name="Vendor"><Address>0x70</Address><Length>8</Length><pPort>Device</pPort></StringReg>
  <Port Name="Device"/>
</RegisterDescription>"#;

fn setup() -> (GenApi, Memory) {
    (GenApi::parse(XML).unwrap(), Memory(vec![0; 0x100]))
}

#[test]
fn integers_follow_pvalue_to_big_and_little_endian_registers() {
    let (g, mut m) = setup();
    g.write_number(&mut m, "Width", 640.0).unwrap();
    assert_eq!(&m.0[0x10..0x14], &[0, 0, 2, 0x80]);
    assert_eq!(g.read_integer(&mut m, "Width").unwrap(), 640);
    g.write_number(&mut m, "Le16", -2.0).unwrap();
    assert_eq!(&m.0[0x20..0x22], &[0xFE, 0xFF]);
    assert_eq!(g.read_integer(&mut m, "Le16").unwrap(), -2);
    assert_eq!(g.read_integer(&mut m, "Payload").unwrap(), 1281);
}

#[test]
fn masked_fields_use_genicam_big_endian_bit_numbers() {
    let (g, mut m) = setup();
    g.write_enum(&mut m, "Mode", "On").unwrap();
    g.write_number(&mut m, "SourceField", 0xAB as f64).unwrap();
    // LSB 23..MSB 16 counted from the top: value bits 8..16.
    assert_eq!(&m.0[0x30..0x34], &[0, 0, 0xAB, 1]);
    assert_eq!(g.read_enum(&mut m, "Mode").unwrap(), "On");
    g.write_enum(&mut m, "Mode", "Off").unwrap();
    assert_eq!(&m.0[0x30..0x34], &[0, 0, 0xAB, 0]);
}

#[test]
fn converters_floats_indexes_and_commands() {
    let (g, mut m) = setup();
    g.write_number(&mut m, "Rate", 90.5).unwrap();
    assert_eq!(&m.0[0x40..0x44], &90_500u32.to_be_bytes());
    assert_eq!(g.read_number(&mut m, "Rate").unwrap(), 90.5);
    g.write_number(&mut m, "Exposure", 1234.25).unwrap();
    assert_eq!(&m.0[0x48..0x50], &1234.25f64.to_be_bytes());
    m.0[0x63] = 2; // Selector = 2 -> Table at 0x50 + 2 * 4
    g.write_number(&mut m, "Table", 9.0).unwrap();
    assert_eq!(&m.0[0x58..0x5C], &[0, 0, 0, 9]);
    g.execute(&mut m, "Start").unwrap();
    assert_eq!(&m.0[0x68..0x6C], &[0, 0, 0, 7]);
}

#[test]
fn errors_are_typed() {
    let (g, mut m) = setup();
    assert!(matches!(
        g.write_number(&mut m, "Width", 2000.0),
        Err(GenApiError::OutOfRange { max, .. }) if max == 1024.0
    ));
    assert_eq!(
        g.read_number(&mut m, "Height"),
        Err(GenApiError::MissingNode {
            name: "Height".into()
        })
    );
    assert!(matches!(
        g.write_enum(&mut m, "Mode", "Maybe"),
        Err(GenApiError::UnknownEntry { .. })
    ));
    assert!(matches!(
        g.write_number(&mut m, "ReadOnly", 1.0),
        Err(GenApiError::NotWritable { .. })
    ));
    assert!(matches!(
        g.read_number(&mut m, "Loop"),
        Err(GenApiError::TooDeep { .. })
    ));
    assert!(matches!(
        g.read_number(&mut m, "Vendor"),
        Err(GenApiError::UnsupportedNode { kind, .. }) if kind == "StringReg"
    ));
    m.0[0x32] = 5;
    assert!(matches!(
        g.read_enum(&mut m, "Source"),
        Err(GenApiError::UnknownEnumValue { value: 5, .. })
    ));
    assert!(matches!(
        GenApi::parse("<RegisterDescription"),
        Err(GenApiError::Xml(_))
    ));
    assert!(matches!(
        GenApi::parse("<Other/>"),
        Err(GenApiError::Xml(_))
    ));
    assert!(matches!(
        GenApi::parse(
            r#"<RegisterDescription><IntReg Name="X"><Address>zz</Address></IntReg></RegisterDescription>"#
        ),
        Err(GenApiError::BadValue {
            element: "Address",
            ..
        })
    ));
    assert!(matches!(
        GenApi::parse(
            r#"<RegisterDescription><IntReg Name="X"><Address>0</Address><Length>9</Length></IntReg></RegisterDescription>"#
        ),
        Err(GenApiError::BadLength { length: 9, .. })
    ));
}

#[test]
fn first_url_forms() {
    let mut raw = b"Local:arv-fake-camera.xml;10000;3e67".to_vec();
    raw.resize(512, 0);
    let url = xml_url::parse_local_url(&raw).unwrap();
    assert_eq!(
        (url.file_name.as_str(), url.address, url.length),
        ("arv-fake-camera.xml", 0x10000, 0x3E67)
    );
    let url =
        xml_url::parse_local_url(b"local:///Cam.ZIP;0x8000;0x100?SchemaVersion=1.1.0").unwrap();
    assert!(url.is_zip());
    assert_eq!((url.address, url.length), (0x8000, 0x100));
    assert!(matches!(
        xml_url::parse_local_url(b"http://example.invalid/cam.xml"),
        Err(XmlUrlError::Unsupported { .. })
    ));
    assert!(matches!(
        xml_url::parse_local_url(b"Local:a.xml;0;ffffffff"),
        Err(XmlUrlError::TooLarge { .. })
    ));
}

#[test]
fn bad_zips_are_typed_errors() {
    assert!(matches!(
        xml_url::unzip_first(b"PK"),
        Err(XmlUrlError::Zip { .. })
    ));
    let mut stored = vec![0x50, 0x4B, 0x03, 0x04, 20, 0, 0, 0, 9, 0];
    stored.resize(30, 0);
    assert!(matches!(
        xml_url::unzip_first(&stored),
        Err(XmlUrlError::Zip { .. })
    ));
    // A stored (method 0) entry of 3 bytes.
    let mut ok = vec![0x50, 0x4B, 0x03, 0x04, 20, 0, 0, 0, 0, 0, 0, 0, 0, 0];
    ok.extend_from_slice(&[0; 4]); // crc
    ok.extend_from_slice(&3u32.to_le_bytes());
    ok.extend_from_slice(&3u32.to_le_bytes());
    ok.extend_from_slice(&1u16.to_le_bytes());
    ok.extend_from_slice(&0u16.to_le_bytes());
    ok.push(b'a');
    ok.extend_from_slice(b"xyz");
    assert_eq!(xml_url::unzip_first(&ok).unwrap(), b"xyz");
}

/// A memory port that counts device accesses, to see what the cache saves.
struct Counting {
    memory: Memory,
    reads: usize,
    writes: usize,
}

impl RegisterPort for Counting {
    fn read(&mut self, address: u64, buf: &mut [u8]) -> Result<(), String> {
        self.reads += 1;
        self.memory.read(address, buf)
    }
    fn write(&mut self, address: u64, data: &[u8]) -> Result<(), String> {
        self.writes += 1;
        self.memory.write(address, data)
    }
}

fn counting(size: usize) -> Counting {
    Counting {
        memory: Memory(vec![0; size]),
        reads: 0,
        writes: 0,
    }
}

const CACHE_XML: &str = r#"<RegisterDescription>
  <IntReg Name="Through"><Address>0x80</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Cachable>WriteThrough</Cachable><Endianess>BigEndian</Endianess></IntReg>
  <IntReg Name="Around"><Address>0x84</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Cachable>WriteAround</Cachable><Endianess>BigEndian</Endianess></IntReg>
  <IntReg Name="Never"><Address>0x88</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Cachable>NoCache</Cachable><Endianess>BigEndian</Endianess></IntReg>
  <IntReg Name="Unmarked"><Address>0x8C</Address><Length>4</Length>
    <pPort>Device</pPort><Endianess>BigEndian</Endianess></IntReg>
  <MaskedIntReg Name="Low"><Address>0x90</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Cachable>WriteThrough</Cachable><LSB>31</LSB><MSB>24</MSB>
    <Endianess>BigEndian</Endianess></MaskedIntReg>
  <MaskedIntReg Name="High"><Address>0x90</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Cachable>WriteThrough</Cachable><LSB>7</LSB><MSB>0</MSB>
    <Endianess>BigEndian</Endianess></MaskedIntReg>
  <IntReg Name="WidthMax"><Address>0x94</Address><Length>4</Length><AccessMode>RO</AccessMode>
    <pPort>Device</pPort><Cachable>WriteThrough</Cachable><pInvalidator>Binning</pInvalidator>
    <Endianess>BigEndian</Endianess></IntReg>
  <Integer Name="Binning"><pValue>BinningReg</pValue><Min>1</Min><Max>4</Max></Integer>
  <IntReg Name="BinningReg"><Address>0x98</Address><Length>4</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort><Endianess>BigEndian</Endianess></IntReg>
  <Enumeration Name="LutSelector">
    <EnumEntry Name="Red"><Value>0</Value></EnumEntry><EnumEntry Name="Blue"><Value>1</Value></EnumEntry>
    <pValue>LutIndex</pValue><pSelected>LutValue</pSelected></Enumeration>
  <Integer Name="LutIndex"><Value>0</Value></Integer>
  <Integer Name="LutValue"><pValue>LutReg</pValue></Integer>
  <IntReg Name="LutReg"><Address>0xA0</Address><pIndex Offset="4">LutIndex</pIndex><Length>4</Length>
    <AccessMode>RW</AccessMode><pPort>Device</pPort><Cachable>WriteThrough</Cachable>
    <Endianess>BigEndian</Endianess></IntReg>
  <StringReg Name="Model"><Address>0xC0</Address><Length>16</Length><AccessMode>RO</AccessMode>
    <pPort>Device</pPort><Cachable>WriteThrough</Cachable></StringReg>
  <StringReg Name="UserName"><Address>0xD0</Address><Length>8</Length><AccessMode>RW</AccessMode>
    <pPort>Device</pPort></StringReg>
  <StructReg Comment="two fields of one register">
    <Address>0xE0</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
    <Endianess>BigEndian</Endianess>
    <StructEntry Name="FieldA"><LSB>3</LSB><MSB>0</MSB></StructEntry>
    <StructEntry Name="FieldB"><Bit>31</Bit><AccessMode>RO</AccessMode></StructEntry>
  </StructReg>
  <Port Name="Device"/>
</RegisterDescription>"#;

#[test]
fn cachable_registers_are_read_once_and_writes_keep_or_drop_them() {
    let g = GenApi::parse(CACHE_XML).unwrap();
    let mut p = counting(0x100);
    p.memory.0[0x83] = 5;
    assert_eq!(g.read_integer(&mut p, "Through").unwrap(), 5);
    assert_eq!(g.read_integer(&mut p, "Through").unwrap(), 5);
    assert_eq!(p.reads, 1, "WriteThrough: the second read is cached");
    // The device changing it behind our back is not seen until invalidated.
    p.memory.0[0x83] = 6;
    assert_eq!(g.read_integer(&mut p, "Through").unwrap(), 5);
    g.invalidate_cache();
    assert_eq!(g.read_integer(&mut p, "Through").unwrap(), 6);
    assert_eq!(p.reads, 2);
    // WriteThrough: the written value is what the next read returns, unread.
    g.write_number(&mut p, "Through", 9.0).unwrap();
    assert_eq!(g.read_integer(&mut p, "Through").unwrap(), 9);
    assert_eq!((p.reads, p.writes), (2, 1));
    assert_eq!(&p.memory.0[0x80..0x84], &[0, 0, 0, 9]);

    // WriteAround: cached reads, but a write drops the value.
    let reads = p.reads;
    g.read_integer(&mut p, "Around").unwrap();
    g.read_integer(&mut p, "Around").unwrap();
    assert_eq!(p.reads, reads + 1);
    g.write_number(&mut p, "Around", 3.0).unwrap();
    assert_eq!(g.read_integer(&mut p, "Around").unwrap(), 3);
    assert_eq!(p.reads, reads + 2);

    // NoCache, and no <Cachable> at all: every read goes to the device.
    let reads = p.reads;
    for _ in 0..2 {
        g.read_integer(&mut p, "Never").unwrap();
        g.read_integer(&mut p, "Unmarked").unwrap();
    }
    assert_eq!(p.reads, reads + 4);
}

#[test]
fn a_write_drops_cached_fields_of_the_same_register_and_invalidated_nodes() {
    let g = GenApi::parse(CACHE_XML).unwrap();
    let mut p = counting(0x100);
    p.memory.0[0x90..0x94].copy_from_slice(&[0xAA, 0, 0, 0x11]);
    assert_eq!(g.read_integer(&mut p, "Low").unwrap(), 0x11);
    assert_eq!(g.read_integer(&mut p, "High").unwrap(), 0xAA);
    let reads = p.reads;
    // Low's write changes the register High caches: High's read-modify-write
    // must not start from stale bytes and undo it.
    g.write_number(&mut p, "Low", 0x22 as f64).unwrap();
    g.write_number(&mut p, "High", 0xBB as f64).unwrap();
    assert_eq!(&p.memory.0[0x90..0x94], &[0xBB, 0, 0, 0x22]);
    assert_eq!(g.read_integer(&mut p, "Low").unwrap(), 0x22);
    assert_eq!(g.read_integer(&mut p, "High").unwrap(), 0xBB);
    assert_eq!(
        p.reads,
        reads + 2,
        "High re-read before its write, Low after"
    );

    // WidthMax names Binning as its invalidator.
    p.memory.0[0x97] = 100;
    assert_eq!(g.read_integer(&mut p, "WidthMax").unwrap(), 100);
    p.memory.0[0x97] = 50; // what the device computes for binning 2
    assert_eq!(g.read_integer(&mut p, "WidthMax").unwrap(), 100);
    g.write_number(&mut p, "Binning", 2.0).unwrap();
    assert_eq!(g.read_integer(&mut p, "WidthMax").unwrap(), 50);
}

#[test]
fn selectors_steer_the_selected_feature_and_the_cache_follows_the_address() {
    let g = GenApi::parse(CACHE_XML).unwrap();
    let mut p = counting(0x100);
    assert_eq!(g.selectors_of("LutValue"), vec!["LutSelector".to_string()]);
    assert!(g.selectors_of("Through").is_empty());
    g.write_number(&mut p, "LutValue", 7.0).unwrap();
    // The selector's value lives in the node (<Value>): writable host side.
    g.write_enum(&mut p, "LutSelector", "Blue").unwrap();
    assert_eq!(g.read_enum(&mut p, "LutSelector").unwrap(), "Blue");
    assert_eq!(
        g.read_integer(&mut p, "LutValue").unwrap(),
        0,
        "Blue's own entry"
    );
    g.write_number(&mut p, "LutValue", 8.0).unwrap();
    assert_eq!(&p.memory.0[0xA0..0xA8], &[0, 0, 0, 7, 0, 0, 0, 8]);
    g.write_enum(&mut p, "LutSelector", "Red").unwrap();
    assert_eq!(g.read_integer(&mut p, "LutValue").unwrap(), 7);
}

#[test]
fn string_registers_read_to_the_nul_and_write_padded() {
    let g = GenApi::parse(CACHE_XML).unwrap();
    let mut p = counting(0x100);
    p.memory.0[0xC0..0xC7].copy_from_slice(b"Cam-9\0x");
    assert!(g.is_string("Model"));
    assert_eq!(g.read_string(&mut p, "Model").unwrap(), "Cam-9");
    assert_eq!(g.read_string(&mut p, "Model").unwrap(), "Cam-9");
    assert_eq!(p.reads, 1, "one READMEM of 16 bytes, then cached");
    p.memory.0[0xD0..0xD8].copy_from_slice(b"xxxxxxxx");
    g.write_string(&mut p, "UserName", "dome").unwrap();
    assert_eq!(&p.memory.0[0xD0..0xD8], b"dome\0\0\0\0");
    g.write_string(&mut p, "UserName", "8 bytes!").unwrap();
    assert_eq!(g.read_string(&mut p, "UserName").unwrap(), "8 bytes!");
    assert_eq!(
        g.write_string(&mut p, "UserName", "nine byte"),
        Err(GenApiError::StringTooLong {
            name: "UserName".into(),
            len: 9,
            max: 8
        })
    );
    assert!(matches!(
        g.write_string(&mut p, "Model", "x"),
        Err(GenApiError::NotWritable { .. })
    ));
    assert!(matches!(
        g.read_string(&mut p, "Through"),
        Err(GenApiError::UnsupportedNode { .. })
    ));
}

#[test]
fn struct_entries_are_fields_of_their_register() {
    let g = GenApi::parse(CACHE_XML).unwrap();
    let mut p = counting(0x100);
    p.memory.0[0xE0..0xE4].copy_from_slice(&[0, 0, 0, 0x01]);
    g.write_number(&mut p, "FieldA", 0xA as f64).unwrap();
    assert_eq!(&p.memory.0[0xE0..0xE4], &[0xA0, 0, 0, 0x01]);
    assert_eq!(g.read_integer(&mut p, "FieldB").unwrap(), 1);
    assert!(matches!(
        g.write_number(&mut p, "FieldB", 0.0),
        Err(GenApiError::NotWritable { .. })
    ));
    // Bit numbers outside the register are a typed error, not a panic.
    let bad = GenApi::parse(
        r#"<RegisterDescription><MaskedIntReg Name="F"><Address>0</Address><Length>1</Length>
        <LSB>40</LSB><MSB>3</MSB><Endianess>BigEndian</Endianess></MaskedIntReg></RegisterDescription>"#,
    )
    .unwrap();
    assert!(matches!(
        bad.read_number(&mut p, "F"),
        Err(GenApiError::BadValue { .. })
    ));
}

/// The simulator's own GenICam XML, as any client reads it.
const SIM_XML: &str = include_str!("../../simulator/src/gige_camera.xml");

#[test]
fn simulator_xml_strings_cache_and_trigger_selector() {
    let g = GenApi::parse(SIM_XML).unwrap();
    let mut p = counting(0x1_0100);
    p.memory.0[0x68..0x6F].copy_from_slice(b"SimCam\0");
    assert_eq!(g.read_string(&mut p, "DeviceModelName").unwrap(), "SimCam");
    p.memory.0[0x1_0000..0x1_0004].copy_from_slice(&2668u32.to_be_bytes());
    // Width's Max is the (cached, read-only) SensorWidth: one read for two writes.
    g.write_number(&mut p, "Width", 640.0).unwrap();
    let reads = p.reads;
    g.write_number(&mut p, "Width", 320.0).unwrap();
    assert_eq!(p.reads, reads, "SensorWidth and Width come from the cache");
    assert_eq!(g.read_integer(&mut p, "Width").unwrap(), 320);
    assert_eq!(p.reads, reads);
    assert_eq!(
        g.selectors_of("TriggerMode"),
        vec!["TriggerSelector".to_string()]
    );
    g.write_enum(&mut p, "TriggerSelector", "FrameStart")
        .unwrap();
    g.write_enum(&mut p, "TriggerMode", "On").unwrap();
    g.write_enum(&mut p, "TriggerSource", "Software").unwrap();
    // Two fields of one register (big-endian bit 31 and bits 23..16): the
    // second write keeps the first's bit.
    assert_eq!(g.read_enum(&mut p, "TriggerMode").unwrap(), "On");
    assert_eq!(g.read_enum(&mut p, "TriggerSource").unwrap(), "Software");
    assert_eq!(&p.memory.0[0x1_001C..0x1_0020], &[0, 0, 1, 1]);
}
