<?xml version="1.0" encoding="utf-8"?>
<RegisterDescription ModelName="SimGigE" VendorName="lightstage" ToolTip="Simulated lightstage GigE Vision camera"
  StandardNameSpace="None" SchemaMajorVersion="1" SchemaMinorVersion="1" SchemaSubMinorVersion="0"
  MajorVersion="1" MinorVersion="0" SubMinorVersion="0" ProductGuid="6C6C7300-0000-0000-0000-000000000001"
  VersionGuid="6C6C7300-0000-0000-0000-000000000002"
  xmlns="http://www.genicam.org/GenApi/Version_1_1" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
  xsi:schemaLocation="http://www.genicam.org/GenApi/Version_1_1 http://www.genicam.org/GenApi/GenApiSchema_Version_1_1.xsd">
  <Category Name="Root" NameSpace="Standard">
    <pFeature>DeviceControl</pFeature>
    <pFeature>ImageFormatControl</pFeature>
    <pFeature>AcquisitionControl</pFeature>
    <pFeature>AnalogControl</pFeature>
    <pFeature>TransportLayerControl</pFeature>
  </Category>
  <Category Name="DeviceControl" NameSpace="Standard">
    <pFeature>DeviceVendorName</pFeature>
    <pFeature>DeviceModelName</pFeature>
    <pFeature>DeviceSerialNumber</pFeature>
  </Category>
  <Category Name="ImageFormatControl" NameSpace="Standard">
    <pFeature>SensorWidth</pFeature>
    <pFeature>SensorHeight</pFeature>
    <pFeature>Width</pFeature>
    <pFeature>Height</pFeature>
    <pFeature>PixelFormat</pFeature>
  </Category>
  <Category Name="AcquisitionControl" NameSpace="Standard">
    <pFeature>AcquisitionMode</pFeature>
    <pFeature>AcquisitionStart</pFeature>
    <pFeature>AcquisitionStop</pFeature>
    <pFeature>AcquisitionFrameRate</pFeature>
    <pFeature>TriggerSelector</pFeature>
    <pFeature>TriggerMode</pFeature>
    <pFeature>TriggerSource</pFeature>
    <pFeature>TriggerSoftware</pFeature>
    <pFeature>ExposureTime</pFeature>
  </Category>
  <Category Name="AnalogControl" NameSpace="Standard">
    <pFeature>Gain</pFeature>
  </Category>
  <Category Name="TransportLayerControl" NameSpace="Standard">
    <pFeature>PayloadSize</pFeature>
    <pFeature>GevSCPSPacketSize</pFeature>
  </Category>

  <StringReg Name="DeviceVendorName" NameSpace="Standard">
    <Address>0x48</Address><Length>32</Length><AccessMode>RO</AccessMode><pPort>Device</pPort>
  </StringReg>
  <StringReg Name="DeviceModelName" NameSpace="Standard">
    <Address>0x68</Address><Length>32</Length><AccessMode>RO</AccessMode><pPort>Device</pPort>
  </StringReg>
  <StringReg Name="DeviceSerialNumber" NameSpace="Standard">
    <Address>0xD8</Address><Length>16</Length><AccessMode>RO</AccessMode><pPort>Device</pPort>
  </StringReg>

  <Integer Name="SensorWidth" NameSpace="Standard">
    <pValue>SensorWidthReg</pValue>
  </Integer>
  <IntReg Name="SensorWidthReg">
    <Address>0x10000</Address><Length>4</Length><AccessMode>RO</AccessMode><pPort>Device</pPort><Cachable>WriteThrough</Cachable>
    <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </IntReg>
  <Integer Name="SensorHeight" NameSpace="Standard">
    <pValue>SensorHeightReg</pValue>
  </Integer>
  <IntReg Name="SensorHeightReg">
    <Address>0x10004</Address><Length>4</Length><AccessMode>RO</AccessMode><pPort>Device</pPort><Cachable>WriteThrough</Cachable>
    <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </IntReg>
  <Integer Name="Width" NameSpace="Standard">
    <pValue>WidthReg</pValue><Min>8</Min><pMax>SensorWidth</pMax><Inc>1</Inc>
  </Integer>
  <IntReg Name="WidthReg">
    <Address>0x10008</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort><Cachable>WriteThrough</Cachable>
    <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </IntReg>
  <Integer Name="Height" NameSpace="Standard">
    <pValue>HeightReg</pValue><Min>1</Min><pMax>SensorHeight</pMax><Inc>1</Inc>
  </Integer>
  <IntReg Name="HeightReg">
    <Address>0x1000C</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort><Cachable>WriteThrough</Cachable>
    <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </IntReg>
  <Enumeration Name="PixelFormat" NameSpace="Standard">
    <EnumEntry Name="Mono8" NameSpace="Standard"><Value>0x01080001</Value></EnumEntry>
    <EnumEntry Name="BayerRG8" NameSpace="Standard"><Value>0x01080009</Value></EnumEntry>
    <pValue>PixelFormatReg</pValue>
  </Enumeration>
  <IntReg Name="PixelFormatReg">
    <Address>0x10010</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort><Cachable>WriteThrough</Cachable>
    <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </IntReg>

  <Enumeration Name="AcquisitionMode" NameSpace="Standard">
    <EnumEntry Name="Continuous" NameSpace="Standard"><Value>0</Value></EnumEntry>
    <Value>0</Value>
  </Enumeration>
  <Command Name="AcquisitionStart" NameSpace="Standard">
    <pValue>AcquisitionCommandReg</pValue><CommandValue>1</CommandValue>
  </Command>
  <Command Name="AcquisitionStop" NameSpace="Standard">
    <pValue>AcquisitionCommandReg</pValue><CommandValue>0</CommandValue>
  </Command>
  <IntReg Name="AcquisitionCommandReg">
    <Address>0x10014</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
    <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </IntReg>
  <Float Name="AcquisitionFrameRate" NameSpace="Standard">
    <pValue>AcquisitionFrameRateConverter</pValue><Min>0.1</Min><Max>1000.0</Max><Unit>Hz</Unit>
  </Float>
  <Converter Name="AcquisitionFrameRateConverter">
    <FormulaTo>FROM * 1000</FormulaTo>
    <FormulaFrom>TO / 1000</FormulaFrom>
    <pValue>AcquisitionFrameRateMilliHzReg</pValue>
  </Converter>
  <IntReg Name="AcquisitionFrameRateMilliHzReg">
    <Address>0x10018</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
    <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </IntReg>
  <Enumeration Name="TriggerSelector" NameSpace="Standard">
    <EnumEntry Name="FrameStart" NameSpace="Standard"><Value>0</Value></EnumEntry>
    <Value>0</Value>
    <pSelected>TriggerMode</pSelected><pSelected>TriggerSource</pSelected>
    <pSelected>TriggerSoftware</pSelected>
  </Enumeration>
  <Enumeration Name="TriggerMode" NameSpace="Standard">
    <EnumEntry Name="Off" NameSpace="Standard"><Value>0</Value></EnumEntry>
    <EnumEntry Name="On" NameSpace="Standard"><Value>1</Value></EnumEntry>
    <pValue>TriggerModeBit</pValue>
  </Enumeration>
  <MaskedIntReg Name="TriggerModeBit">
    <Address>0x1001C</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort><Cachable>WriteThrough</Cachable>
    <Bit>31</Bit><Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </MaskedIntReg>
  <Enumeration Name="TriggerSource" NameSpace="Standard">
    <EnumEntry Name="Line0" NameSpace="Standard"><Value>0</Value></EnumEntry>
    <EnumEntry Name="Software" NameSpace="Standard"><Value>1</Value></EnumEntry>
    <pValue>TriggerSourceField</pValue>
  </Enumeration>
  <MaskedIntReg Name="TriggerSourceField">
    <Address>0x1001C</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort><Cachable>WriteThrough</Cachable>
    <LSB>23</LSB><MSB>16</MSB><Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </MaskedIntReg>
  <Command Name="TriggerSoftware" NameSpace="Standard">
    <pValue>TriggerSoftwareReg</pValue><CommandValue>1</CommandValue>
  </Command>
  <IntReg Name="TriggerSoftwareReg">
    <Address>0x10020</Address><Length>4</Length><AccessMode>WO</AccessMode><pPort>Device</pPort>
    <Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </IntReg>
  <Float Name="ExposureTime" NameSpace="Standard">
    <pValue>ExposureTimeReg</pValue><Min>10.0</Min><Max>1000000.0</Max><Unit>us</Unit>
  </Float>
  <FloatReg Name="ExposureTimeReg">
    <Address>0x10028</Address><Length>8</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
    <Endianess>BigEndian</Endianess>
  </FloatReg>
  <Float Name="Gain" NameSpace="Standard">
    <pValue>GainReg</pValue><Min>0.0</Min><Max>24.0</Max><Unit>dB</Unit>
  </Float>
  <FloatReg Name="GainReg">
    <Address>0x10030</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
    <Endianess>BigEndian</Endianess>
  </FloatReg>
  <IntSwissKnife Name="PayloadSize" NameSpace="Standard">
    <pVariable Name="W">Width</pVariable>
    <pVariable Name="H">Height</pVariable>
    <pVariable Name="PF">PixelFormatReg</pVariable>
    <Formula>W * H * ((PF &gt;&gt; 16) &amp; 0xFF) / 8</Formula>
  </IntSwissKnife>
  <Integer Name="GevSCPSPacketSize" NameSpace="Standard">
    <pValue>GevSCPSPacketSizeReg</pValue><Min>576</Min><Max>9000</Max>
  </Integer>
  <MaskedIntReg Name="GevSCPSPacketSizeReg">
    <Address>0xD04</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort>
    <LSB>31</LSB><MSB>16</MSB><Sign>Unsigned</Sign><Endianess>BigEndian</Endianess>
  </MaskedIntReg>
  <Port Name="Device" NameSpace="Standard"/>
</RegisterDescription>
