//! `lightstage certs make`: a self-signed certificate and its key for
//! `serve` or `node serve` (docs/security.md, "Certificates").
//!
//! ECDSA P-256 signed by aws-lc-rs (rcgen's `aws_lc_rs` backend, the
//! provider rustls already uses), written as PEM; the key file is created
//! mode 0600 and never overwritten. The printed fingerprint is the SHA-256
//! of the certificate's DER as 64 lowercase hex digits: what a node's
//! `tls_sha256` pin is (openssl's colon form is accepted there too).

use std::io::Write;
use std::net::IpAddr;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};

/// The certificate's file name in `--out`.
pub(crate) const CERT_FILE: &str = "cert.pem";
/// The key's file name in `--out`.
pub(crate) const KEY_FILE: &str = "key.pem";
/// Longest validity: what testssl.sh and browsers accept for a
/// certificate issued now.
const MAX_DAYS: u32 = 825;

#[derive(Debug, Subcommand)]
pub(crate) enum CertsCommand {
    /// Write a self-signed certificate (`cert.pem`) and its key (`key.pem`,
    /// mode 0600) into DIR, and print the certificate's SHA-256 (the
    /// `tls_sha256` a controller pins a node by).
    Make(MakeArgs),
}

#[derive(Debug, Args)]
pub(crate) struct MakeArgs {
    /// The directory to write into (created if missing); existing files
    /// are never overwritten.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The host name clients use (the certificate's subject and first
    /// DNS name), e.g. the node's name on the capture network.
    #[arg(long, value_name = "HOST")]
    name: String,
    /// An IP address clients use, repeatable (e.g. the node's address).
    #[arg(long, value_name = "IP")]
    ip: Vec<IpAddr>,
    /// Days the certificate is valid, from now (1 to 825).
    #[arg(long, default_value_t = 397, value_parser = clap::value_parser!(u32).range(1..=MAX_DAYS as i64))]
    days: u32,
}

pub(crate) fn run(command: &CertsCommand) -> anyhow::Result<()> {
    match command {
        CertsCommand::Make(args) => make(args),
    }
}

fn make(args: &MakeArgs) -> anyhow::Result<()> {
    let made = self_signed(&args.name, &args.ip, args.days)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let cert_path = args.out.join(CERT_FILE);
    let key_path = args.out.join(KEY_FILE);
    for path in [&cert_path, &key_path] {
        if path.exists() {
            anyhow::bail!(
                "{} exists; certs make never overwrites a certificate or key (remove it, or \
                 choose another --out)",
                path.display()
            );
        }
    }
    // The key first, so a failure leaves no certificate without its key.
    write_new(&key_path, 0o600, &pem("PRIVATE KEY", &made.key_der))?;
    write_new(&cert_path, 0o644, &pem("CERTIFICATE", &made.cert_der))?;
    let fingerprint = lightstage_schemas::nodes::format_tls_sha256(
        &lightstage_take::tls::cert_sha256(&made.cert_der),
    );
    println!(
        "wrote {} and {} (mode 0600), valid {} days",
        cert_path.display(),
        key_path.display(),
        args.days
    );
    println!("tls_sha256 = \"{fingerprint}\"");
    Ok(())
}

/// A certificate and its PKCS#8 key, both DER.
struct Made {
    cert_der: Vec<u8>,
    key_der: Vec<u8>,
}

fn self_signed(name: &str, ips: &[IpAddr], days: u32) -> anyhow::Result<Made> {
    use rcgen::{
        CertificateParams, DnType, ExtendedKeyUsagePurpose, KeyPair, KeyUsagePurpose, SanType,
    };
    let mut params = CertificateParams::new(vec![name.to_owned()])
        .with_context(|| format!("--name {name:?}: not a DNS name"))?;
    params
        .subject_alt_names
        .extend(ips.iter().map(|ip| SanType::IpAddress(*ip)));
    params.distinguished_name.push(DnType::CommonName, name);
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .context("the system clock is before 1970")?;
    let now = time::OffsetDateTime::from_unix_timestamp(now.as_secs() as i64)
        .context("the system clock is out of range")?;
    params.not_before = now;
    params.not_after = now + time::Duration::days(i64::from(days));
    let key = KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256).context("a P-256 key")?;
    let cert = params
        .self_signed(&key)
        .context("signing the certificate")?;
    Ok(Made {
        cert_der: cert.der().to_vec(),
        key_der: key.serialize_der(),
    })
}

/// `der` as a PEM block of `label`, lines of 64 characters.
fn pem(label: &str, der: &[u8]) -> String {
    use base64::Engine;
    let text = base64::engine::general_purpose::STANDARD.encode(der);
    let mut out = format!("-----BEGIN {label}-----\n");
    for line in text.as_bytes().chunks(64) {
        out.push_str(std::str::from_utf8(line).unwrap_or_default());
        out.push('\n');
    }
    out.push_str(&format!("-----END {label}-----\n"));
    out
}

/// Creates `path` with `mode` (it must not exist) and writes `text`.
fn write_new(path: &Path, mode: u32, text: &str) -> anyhow::Result<()> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("creating {}", path.display()))?;
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_made_certificate_serves_and_pins_by_its_der() {
        let made = self_signed("node-1.lab", &["192.0.2.7".parse().unwrap()], 30).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let cert = dir.path().join(CERT_FILE);
        let key = dir.path().join(KEY_FILE);
        write_new(&key, 0o600, &pem("PRIVATE KEY", &made.key_der)).unwrap();
        write_new(&cert, 0o644, &pem("CERTIFICATE", &made.cert_der)).unwrap();
        let tls = lightstage_api::tls::load(&cert, &key).unwrap();
        assert_eq!(*tls.leaf_der, made.cert_der);
        // Never overwritten.
        assert!(write_new(&key, 0o600, "x").is_err());
    }
}
