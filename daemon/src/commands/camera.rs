//! `lightstage camera grab`: frames from a camera to PNG + JSON files.

use std::fs::File;
use std::io::BufWriter;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, ToSocketAddrs, UdpSocket};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use lightstage_drivers::camera::{CameraControl, CameraStream, Feature, FeatureValue, Frame};
use lightstage_drivers::gige::gvcp::GVCP_PORT;
use lightstage_drivers::gige::{GigeCamera, GvcpConfig, StreamOptions, UdpTransport};
use lightstage_drivers::uri::DeviceUri;
use serde_json::json;

#[derive(Debug, Subcommand)]
pub(crate) enum CameraCommand {
    /// Grab frames: a PNG of the raw mosaic and a JSON sidecar per frame;
    /// prints the stream statistics as JSON.
    Grab(GrabArgs),
    /// Give the GigE Vision camera with MAC a static address (GVCP
    /// FORCEIP, broadcast on --interface), for a camera on the wrong
    /// subnet; then check by discovery that it answers there.
    ForceIp(ForceIpArgs),
}

#[derive(Debug, Args)]
pub(crate) struct ForceIpArgs {
    /// The camera's MAC, aa:bb:cc:dd:ee:ff (from `devices list --discover`).
    mac: String,
    /// The address and prefix length to give it, e.g. 192.0.2.21/24.
    address: String,
    /// The interface the camera is on.
    #[arg(long)]
    interface: String,
    /// Default gateway (0.0.0.0: none).
    #[arg(long, default_value = "0.0.0.0")]
    gateway: Ipv4Addr,
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=60_000))]
    timeout_ms: u64,
}

#[derive(Debug, Args)]
pub(crate) struct GrabArgs {
    /// The camera, e.g. gige://127.0.1.5
    uri: String,
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    frames: u32,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=65_536))]
    width: Option<u32>,
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=65_536))]
    height: Option<u32>,
    /// An enumeration entry of the camera's PixelFormat, e.g. Mono8, BayerRG8.
    #[arg(long)]
    pixel_format: Option<String>,
    /// GVSP datagram size (SCPS) in bytes, IP and UDP headers included.
    #[arg(long, default_value_t = 1500, value_parser = clap::value_parser!(u32).range(576..=9000))]
    packet_size: u32,
    /// How long to wait for each frame.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u32).range(1..=600_000))]
    timeout_ms: u32,
}

pub(crate) fn run(command: &CameraCommand) -> anyhow::Result<()> {
    match command {
        CameraCommand::Grab(args) => grab(args),
        CameraCommand::ForceIp(args) => force_ip(args),
    }
}

/// `192.0.2.21/24` as an address and its netmask.
fn address_and_mask(text: &str) -> anyhow::Result<(Ipv4Addr, Ipv4Addr)> {
    let (ip, prefix) = text
        .split_once('/')
        .with_context(|| format!("{text:?}: expected IP/PREFIX, e.g. 192.0.2.21/24"))?;
    let ip: Ipv4Addr = ip
        .parse()
        .with_context(|| format!("{ip:?} is not an IPv4 address"))?;
    let prefix: u32 = prefix
        .parse()
        .ok()
        .filter(|p| (1..=32).contains(p))
        .with_context(|| format!("prefix {prefix:?}: expected 1 to 32"))?;
    let mask = u32::MAX << (32 - prefix);
    Ok((ip, Ipv4Addr::from(mask)))
}

fn force_ip(args: &ForceIpArgs) -> anyhow::Result<()> {
    use lightstage_drivers::gige::discovery;
    use lightstage_drivers::gige::gvcp::ForceIp;
    let mac = discovery::parse_mac(&args.mac)
        .with_context(|| format!("MAC {:?}: expected aa:bb:cc:dd:ee:ff", args.mac))?;
    let (ip, mask) = address_and_mask(&args.address).context("ADDRESS")?;
    let on = discovery::interfaces(Some(&args.interface)).context("--interface")?;
    let timeout = std::time::Duration::from_millis(args.timeout_ms);
    discovery::force_ip(
        &on[0],
        ForceIp {
            mac,
            ip: ip.octets(),
            subnet_mask: mask.octets(),
            gateway: args.gateway.octets(),
        },
        timeout,
    )?;
    // The camera says where it is now.
    let found = discovery::discover(&on, timeout)?;
    let now = found.iter().find(|d| d.info.mac == mac);
    match now {
        Some(d) if d.info.current_ip == ip.octets() => {
            println!(
                "{}",
                json!({
                    "mac": discovery::format_mac(&mac),
                    "ip": ip.to_string(),
                    "subnet_mask": mask.to_string(),
                    "uri": format!("gige://{ip}"),
                    "reachable": d.reachable,
                })
            );
            Ok(())
        }
        Some(d) => bail!(
            "the camera acknowledged FORCEIP but reports {}",
            Ipv4Addr::from(d.info.current_ip)
        ),
        None => bail!("the camera acknowledged FORCEIP but no longer answers discovery"),
    }
}

/// The local address the kernel routes towards `peer` (no packet is sent).
fn local_ip_towards(peer: SocketAddr) -> anyhow::Result<Ipv4Addr> {
    let probe = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0))?;
    probe.connect(peer)?;
    match probe.local_addr()?.ip() {
        IpAddr::V4(ip) => Ok(ip),
        IpAddr::V6(ip) => bail!("no IPv4 route to {peer} (local address {ip})"),
    }
}

fn grab(args: &GrabArgs) -> anyhow::Result<()> {
    let uri: DeviceUri = args.uri.parse()?;
    let DeviceUri::Gige { host } = uri else {
        bail!(
            "camera grab supports gige://HOST URIs only, got `{}`",
            args.uri
        );
    };
    let peer = (host.as_str(), GVCP_PORT)
        .to_socket_addrs()
        .with_context(|| format!("resolving `{host}`"))?
        .find(SocketAddr::is_ipv4)
        .with_context(|| format!("`{host}` has no IPv4 address"))?;
    let local = local_ip_towards(peer)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;

    let control = UdpTransport::bind(local, peer)?;
    let mut camera = GigeCamera::open(control, GvcpConfig::default())
        .with_context(|| format!("opening {}", args.uri))?;
    if let Some(w) = args.width {
        camera.set_feature(Feature::Width, FeatureValue::Integer(i64::from(w)))?;
    }
    if let Some(h) = args.height {
        camera.set_feature(Feature::Height, FeatureValue::Integer(i64::from(h)))?;
    }
    if let Some(pf) = &args.pixel_format {
        camera.set_feature(Feature::PixelFormat, FeatureValue::Enumeration(pf.clone()))?;
    }
    let stream_socket = UdpTransport::bind(local, peer)?;
    // Best effort: the system may cap it (net.core.rmem_max).
    let _ = stream_socket.set_recv_buffer(lightstage_capture::cameras::GRAB_RECV_BUFFER_BYTES);
    let port = stream_socket.local_addr()?.port();
    let mut stream = camera.open_stream(
        stream_socket,
        local,
        port,
        StreamOptions {
            packet_size: args.packet_size,
            ..StreamOptions::default()
        },
    )?;
    let heartbeat = camera.start_heartbeat()?;
    camera.execute(Feature::AcquisitionStart)?;
    let mut result = Ok(());
    for n in 0..args.frames {
        match stream.next_frame(args.timeout_ms) {
            Ok(frame) => {
                let written = write_frame(&args.out, n, &frame);
                stream.requeue(frame);
                if let Err(e) = written {
                    result = Err(e);
                    break;
                }
            }
            Err(e) => {
                result = Err(anyhow::Error::new(e).context(format!("frame {n}")));
                break;
            }
        }
    }
    let stopped = camera.execute(Feature::AcquisitionStop);
    heartbeat.stop();
    let s = stream.stats();
    let c = stream.counters();
    println!(
        "{}",
        json!({
            "completed": s.completed,
            "failed": s.failed,
            "underruns": s.underruns,
            "block_id_gaps": s.block_id_gaps,
            "timeouts": s.timeouts,
            "bytes": s.bytes,
            "stray_packets": s.stray_transfers,
            "gvsp": {
                "packets": c.packets,
                "malformed": c.malformed,
                "wrong_size": c.wrong_size,
                "out_of_order": c.out_of_order,
                "duplicates": c.duplicates,
                "resend_requests": c.resend_requests,
                "recovered_packets": c.recovered_packets,
            },
        })
    );
    let _ = camera.close();
    result?;
    stopped?;
    Ok(())
}

fn write_frame(dir: &Path, n: u32, frame: &Frame) -> anyhow::Result<()> {
    let name = format!("frame-{n:05}");
    let meta = json!({
        "block_id": frame.block_id,
        "timestamp": frame.device_timestamp,
        "status": format!("{:?}", frame.status),
        "complete": frame.status.is_complete(),
        "width": frame.width,
        "height": frame.height,
        "pixel_format": frame.pixel_format.name().map_or_else(
            || format!("0x{:08x}", frame.pixel_format.0),
            str::to_string,
        ),
        "image_bytes": frame.image().len(),
    });
    let json_path = dir.join(format!("{name}.json"));
    std::fs::write(&json_path, serde_json::to_string_pretty(&meta)? + "\n")
        .with_context(|| format!("writing {}", json_path.display()))?;
    if frame.pixel_format.bits_per_pixel() != 8 {
        bail!(
            "pixel format 0x{:08x} has {} bits per pixel; only 8-bit formats are written as PNG",
            frame.pixel_format.0,
            frame.pixel_format.bits_per_pixel()
        );
    }
    // An incomplete frame is written too (its holes are zeros), with its
    // status in the sidecar.
    let mut image = frame.image().to_vec();
    image.resize((frame.width as usize) * (frame.height as usize), 0);
    let png_path = dir.join(format!("{name}.png"));
    let file =
        File::create(&png_path).with_context(|| format!("creating {}", png_path.display()))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), frame.width, frame.height);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.write_header()?.write_image_data(&image)?;
    Ok(())
}
