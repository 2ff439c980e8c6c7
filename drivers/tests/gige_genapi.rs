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
