//! `lightstage serve`: the daemon. Opens the dome once, marks takes a dead
//! daemon left behind as interrupted, and serves the HTTP API.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use lightstage_capture::rig::Rig;
use lightstage_daemon::log;
use lightstage_daemon::serve_cmd::{self, TokenChoice};
use lightstage_daemon::service::DomeService;
use lightstage_daemon::settings::{self, Flags, NodeLoss, Role, Settings};
use std::collections::BTreeMap;

#[derive(Debug, Args)]
pub(crate) struct ServeArgs {
    #[command(flatten)]
    daemon: DaemonArgs,
    /// The named tokens (names, scopes and SHA-256s, mode 600), read if it
    /// exists, at start and on SIGHUP (default: `<data>/tokens.json`;
    /// `lightstage token add` writes it).
    #[arg(long, value_name = "FILE")]
    tokens_file: Option<PathBuf>,
    /// Serve the simulated dome (real time, through the real drivers).
    #[arg(long)]
    sim: bool,
    /// Serve the real rig this calibration describes; with --sim, the dome
    /// the simulator emulates (default: the built-in dome).
    #[arg(long)]
    dome: Option<PathBuf>,
    /// Simulated cameras render what the LEDs latched (the simulator's image
    /// formation) instead of sending test images that carry the trigger index.
    #[arg(long)]
    render: bool,
    /// With --render: expose without shot and read noise (about 4x cheaper).
    #[arg(long)]
    no_noise: bool,
    /// The software-timed fallback for every take (no sync generator).
    #[arg(long)]
    software_trigger: bool,
    /// With --sim: the simulator's resolution scale (default: the CI scale,
    /// 1/64). Without --sim it is an error, not ignored.
    #[arg(long, value_parser = crate::commands::render::parse_scale)]
    scale: Option<f64>,
    /// With --sim: a device fault, repeatable (grammar: docs/simulator.md).
    #[arg(long = "sim-fault", value_name = "SPEC", value_parser = check_sim_fault)]
    sim_fault: Vec<String>,
    /// What a take does when a capture node (`devices.nodes`) stops
    /// answering (default: continue).
    #[arg(long, value_enum)]
    on_node_loss: Option<crate::commands::capture::NodeLossArg>,
    /// With --sim: reach the cameras as GigE Vision devices on loopback.
    #[arg(long)]
    gige: bool,
    /// With --gige: camera `i` binds this address plus `i + 1` (default
    /// 127.0.1.0, i.e. 127.0.1.1 onwards), so two simulators can share a host.
    #[arg(long, value_name = "ADDR")]
    gige_base: Option<lightstage_simulator::gige_camera::GigeBase>,
    /// With --sim --gige: start N capture nodes (`lightstage node serve`
    /// processes on loopback ports) sharing the cameras; the daemon is
    /// their controller for every take. They stop when it does.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=64))]
    nodes: Option<u32>,
    /// Where the --nodes processes keep their parts (default: `<data>/nodes`).
    #[arg(long)]
    node_data: Option<PathBuf>,
    /// Disk retention: a take's local copy is deleted (a tombstone
    /// `take.json` with its `s3://` location stays) only once `take verify`
    /// of its copy in the --offload target passes, and only when it is
    /// older than `age` or free space is under `floor` (oldest first, until
    /// it is back over); also before a session is refused for space.
    /// `age=7d`, `floor=200G`, or both: `age=7d,floor=200G` (s, m, h, d, w;
    /// K, M, G, T, P in powers of 1024, KB...PB in powers of 1000).
    #[arg(long, value_name = "POLICY", value_parser = parse_retain)]
    retain: Option<lightstage_store::retention::RetainPolicy>,
    /// Test-only fault: the supervision loop blocks for good this many
    /// seconds after start, so systemd's watchdog pings stop.
    #[arg(long, hide = true, value_name = "SECONDS")]
    wedge_supervision_after: Option<f64>,
}

/// The settings `serve` and `node serve` share (docs/config.md).
#[derive(Debug, Args)]
pub(crate) struct DaemonArgs {
    /// The config file (TOML, docs/config.md); without it,
    /// /etc/lightstage/config.toml if it exists. Flags override
    /// environment variables (LIGHTSTAGE_*), which override the file.
    #[arg(long, value_name = "FILE")]
    pub(crate) config: Option<PathBuf>,
    /// Address to listen on (default: loopback, serve 127.0.0.1:8460,
    /// node serve 127.0.0.1:8470). A node's endpoints all need the token.
    /// An address other hosts reach needs --tls-cert and --tls-key, or
    /// --insecure-http.
    #[arg(long)]
    bind: Option<SocketAddr>,
    /// Serve HTTPS with this PEM certificate (chain, leaf first); with
    /// --tls-key. `lightstage certs make` writes both (docs/security.md).
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The PEM private key of --tls-cert (mode 0600); a key that is not the
    /// certificate's is refused at start.
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Serve plain HTTP on a non-loopback --bind (refused without it): the
    /// token and the previews then cross the network in clear, and every
    /// start logs a warning.
    #[arg(long)]
    insecure_http: bool,
    /// Where takes (a node's parts) and the generated token live (serve's
    /// default: `lightstage-data`; a node needs one).
    #[arg(long)]
    data: Option<PathBuf>,
    /// The API token's file, which must exist (default: LIGHTSTAGE_TOKEN,
    /// else `<data>/token`, generated on first start).
    #[arg(long, value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// Log lines as text (default) or one JSON object a line.
    #[arg(long, value_enum)]
    log_format: Option<lightstage_daemon::settings::LogFormat>,
    /// Each finished take (a node's part) is pushed to object storage; with
    /// serve --nodes, every node pushes its parts too.
    #[command(flatten)]
    offload: crate::commands::offload::OffloadArgs,
}

impl DaemonArgs {
    /// The shared flags; the caller adds its own.
    pub(crate) fn flags(&self) -> Flags {
        Flags {
            bind: self.bind,
            data: self.data.clone(),
            token_file: self.token_file.clone(),
            log_format: self.log_format,
            offload: self.offload.offload.clone(),
            offload_rate_mb_s: self.offload.offload_rate_mb_s,
            tls_cert: self.tls_cert.clone(),
            tls_key: self.tls_key.clone(),
            insecure_http: self.insecure_http,
            ..Flags::default()
        }
    }
}

/// The listener the settings ask for, checked before anything else
/// starts: plain HTTP on a non-loopback address only with
/// `insecure_http`, and a certificate whose key is its own.
pub(crate) fn listen(s: &Settings) -> anyhow::Result<serve_cmd::Listen> {
    let insecure = s.check_listen()?;
    let tls = match &s.tls {
        Some(t) => Some(lightstage_api::tls::load(&t.cert.value, &t.key.value)?),
        None => None,
    };
    Ok(serve_cmd::Listen {
        bind: s.bind.value,
        tls,
        insecure,
    })
}

/// A `--sim-fault` checked at parse time, kept as written.
/// How often an idle daemon probes its devices for `GET /api/v1/health`.
const HEALTH_REFRESH: std::time::Duration = std::time::Duration::from_secs(10);

fn parse_retain(text: &str) -> Result<lightstage_store::retention::RetainPolicy, String> {
    text.parse()
        .map_err(|e: lightstage_store::retention::PolicyError| e.to_string())
}

fn check_sim_fault(text: &str) -> Result<String, String> {
    crate::commands::args::parse_sim_fault(text).map(|_| text.to_owned())
}

impl ServeArgs {
    fn flags(&self) -> Flags {
        Flags {
            dome: self.dome.clone(),
            sim: self.sim,
            software_trigger: self.software_trigger,
            on_node_loss: self.on_node_loss.map(|l| match l {
                crate::commands::capture::NodeLossArg::Continue => NodeLoss::Continue,
                crate::commands::capture::NodeLossArg::Abort => NodeLoss::Abort,
            }),
            render: self.render,
            no_noise: self.no_noise,
            scale: self.scale,
            gige: self.gige,
            gige_base: self.gige_base,
            nodes: self.nodes,
            node_data: self.node_data.clone(),
            sim_faults: self.sim_fault.clone(),
            tokens_file: self.tokens_file.clone(),
            retain: self.retain,
            ..self.daemon.flags()
        }
    }
}

/// The process's `LIGHTSTAGE_*` and `AWS_*` variables.
pub(crate) fn environment() -> BTreeMap<String, String> {
    std::env::vars()
        .filter(|(k, _)| k.starts_with("LIGHTSTAGE_") || k.starts_with("AWS_"))
        .collect()
}

/// The settings of `role` from `flags`, the environment and the config
/// file (`--config`, else the default path if it exists).
pub(crate) fn resolve(
    role: Role,
    config: Option<&std::path::Path>,
    flags: &Flags,
) -> anyhow::Result<Settings> {
    let env = environment();
    let file = settings::config_path(config);
    let text = match &file {
        Some(path) => Some(settings::read_config(path)?),
        None => None,
    };
    let file = file.as_deref().zip(text.as_deref());
    Ok(Settings::resolve(role, flags, &env, file)?)
}

/// The token as the settings choose it: a `--token-file` flag, else
/// `LIGHTSTAGE_TOKEN`, else a configured token file, else `<data>/token`.
pub(crate) fn token_choice(s: &Settings) -> TokenChoice {
    let env = std::env::var("LIGHTSTAGE_TOKEN").ok();
    match (&s.token_file, env) {
        (Some(f), _) if f.source == settings::Source::Flag => TokenChoice::File(f.value.clone()),
        (_, Some(token)) => TokenChoice::Env(token),
        (Some(f), None) => TokenChoice::File(f.value.clone()),
        (None, None) => TokenChoice::DataDir(s.data.value.clone()),
    }
}

/// The simulated or real rig the settings name.
fn open_rig(s: &Settings) -> anyhow::Result<Rig> {
    let dome_arg = s
        .dome
        .as_ref()
        .map(|d| (d.value.display().to_string(), d.source.clone()));
    let Some(sim) = &s.sim else {
        let (path, source) = dome_arg.context("a dome")?;
        let dome =
            crate::commands::plan::load_dome(&path).with_context(|| format!("dome ({source})"))?;
        // The daemon starts with what is there; the supervision loop
        // opens the rest as it appears.
        return Rig::open_hardware_tolerant(&dome, path).context("--dome");
    };
    let dome =
        crate::commands::plan::load_dome(dome_arg.as_ref().map_or("sim", |(p, _)| p.as_str()))?;
    let scale = sim
        .scale
        .as_ref()
        .map_or(lightstage_simulator::render::CI_SCALE, |s| s.value);
    let faults = sim
        .faults
        .value
        .iter()
        .map(|f| crate::commands::args::parse_sim_fault(f))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("sim faults ({}): {e}", sim.faults.source))?;
    let faults = lightstage_simulator::faults::SimFaults::new(faults);
    let render = sim.render.value.then_some((!sim.no_noise.value, 0));
    let mut rig = Rig::open_sim_with_faults(
        &dome,
        scale,
        crate::commands::capture::SIM_BAUD,
        render,
        &faults,
    )
    .context("--sim")?;
    if sim.gige.value {
        let base = sim.gige_base.as_ref().map(|b| b.value).unwrap_or_default();
        rig.use_sim_gige(base).context("--gige")?;
    } else if let Some(b) = &sim.gige_base {
        anyhow::bail!("gige_base ({}) needs --gige", b.source);
    }
    Ok(rig)
}

pub(crate) fn run(args: &ServeArgs) -> anyhow::Result<()> {
    let settings = resolve(Role::Serve, args.daemon.config.as_deref(), &args.flags())?;
    lightstage_daemon::log::set_format(settings.log_format.value);
    settings.require_dome()?;
    let listen = listen(&settings)?;
    if let Some(n) = &settings.sim.as_ref().and_then(|s| s.nodes.clone())
        && !settings.sim.as_ref().is_some_and(|s| s.gige.value)
    {
        anyhow::bail!(
            "nodes ({}): capture nodes need the GigE cameras: --gige",
            n.source
        );
    }
    let data = settings.data.value.clone();
    std::fs::create_dir_all(&data).with_context(|| format!("--data {}", data.display()))?;
    let mut rig = open_rig(&settings)?;
    let offload_args = crate::commands::offload::OffloadArgs {
        offload: settings.offload.as_ref().map(|o| o.value.clone()),
        offload_rate_mb_s: settings.offload_rate_mb_s.as_ref().map(|r| r.value),
    };
    let on_node_loss = match settings.on_node_loss.value {
        NodeLoss::Continue => crate::commands::capture::NodeLossArg::Continue,
        NodeLoss::Abort => crate::commands::capture::NodeLossArg::Abort,
    };
    let offloader = offload_args.start()?;
    // The daemon's token, which its capture nodes share.
    let token = token_choice(&settings);
    let daemon_token = || -> anyhow::Result<String> {
        let (token, _) = token.load().context("the API token")?;
        Ok(token.expose().to_string())
    };
    let sim_nodes = settings.sim.as_ref().and_then(|s| s.nodes.as_ref());
    let _nodes = match sim_nodes {
        Some(n) => {
            let data_root = settings
                .sim
                .as_ref()
                .and_then(|s| s.node_data.as_ref())
                .map_or_else(|| data.join("nodes"), |d| d.value.clone());
            let nodes = crate::sim_nodes::start_for_rig(
                &mut rig,
                n.value,
                None,
                &data_root,
                Some(&daemon_token()?),
                on_node_loss.policy(),
                &offload_args.node_args(),
            )?;
            Some(nodes)
        }
        None => None,
    };
    // With `devices.nodes` the daemon is the nodes' controller.
    if sim_nodes.is_none()
        && rig
            .calibration
            .devices
            .as_ref()
            .is_some_and(|d| !d.nodes.is_empty())
    {
        rig.nodes = Some(lightstage_capture::remote::NodeLink {
            token: daemon_token()?,
            on_loss: on_node_loss.policy(),
        });
    }
    let options = lightstage_capture::RunOptions {
        software_trigger: settings.software_trigger.value,
        ..lightstage_capture::RunOptions::default()
    };
    let (service, interrupted) =
        DomeService::with_options(rig, &data, options).context("--data")?;
    // Health answers from these probes; a session probes its own devices
    // again before it is created.
    service.set_supervision(Some(supervision(args.wedge_supervision_after)));
    for id in interrupted {
        log::info(
            SOURCE,
            format!("marked take {id} interrupted (the daemon died while capturing it)"),
        );
    }
    if let Some(offloader) = &offloader {
        log::info(
            SOURCE,
            format!("offloading finished takes to {}", offloader.status().target),
        );
        let offloader = std::sync::Arc::clone(offloader);
        service.set_after_take(std::sync::Arc::new(move |dir, status| {
            let job = lightstage_store::offload::OffloadJob {
                take_id: status.take_id.clone(),
                dir: dir.to_path_buf(),
                part: None,
            };
            if let Err(e) = offloader.enqueue(job) {
                log::warn(SOURCE, e);
            }
        }));
    }
    start_retention(&settings, &service, offloader.as_deref())?;
    log::info(
        SOURCE,
        format!("takes under {}", service.takes_root().display()),
    );
    let l = &settings.limits;
    let limits = serve_cmd::ApiLimits {
        body_limit_bytes: l.body_limit_bytes.value,
        previews_per_s: l.previews_per_s.value,
        sse_keep_alive_ms: l.sse_keep_alive_ms.value,
        failed_logins_per_min: l.failed_logins_per_minute.value,
    };
    let auth = serve_cmd::ServeAuth {
        tokens_file: Some(settings.tokens_file.value.clone()),
        audit_dir: Some(data.clone()),
        secure_cookies: listen.tls.is_some(),
    };
    serve_cmd::serve(Arc::new(service), listen, &token, limits, &auth)?;
    Ok(())
}

/// The daemon's name on its log lines.
const SOURCE: &str = "lightstage";

/// Disk retention, when the settings ask for it: a pass now and every
/// minute on its own thread, one after each offload, and one before a
/// session is refused for space.
fn start_retention(
    settings: &Settings,
    service: &DomeService,
    offloader: Option<&lightstage_store::offload::Offloader>,
) -> anyhow::Result<()> {
    use lightstage_daemon::retention::{RETENTION_EVERY, Retention, Trigger};
    let Some(policy) = &settings.retain else {
        return Ok(());
    };
    // The settings refuse retain without offload.
    let (Some(offloader), Some(target)) = (offloader, &settings.offload) else {
        anyhow::bail!("retain ({}) needs offload", policy.source);
    };
    let check = lightstage_store::retention::BucketCheck::from_env(&target.value)
        .with_context(|| format!("retain ({}): offload {}", policy.source, target.value))?;
    let retention = Arc::new(Retention::new(policy.value, Arc::new(check)));
    log::info(
        SOURCE,
        format!(
            "retention {} ({}): a take's local copy is deleted once verified at {}",
            policy.value, policy.source, target.value
        ),
    );
    let waker = Arc::clone(&retention)
        .start(service.clone(), RETENTION_EVERY)
        .context("starting the retention thread")?;
    offloader.set_on_finished(Arc::new(move |outcome| {
        if outcome.ok {
            waker.offloaded(&outcome.take_id);
        }
    }));
    service.set_make_room(Arc::new(move |service, need_bytes| {
        retention.pass(service, &Trigger::Session { need_bytes });
    }));
    Ok(())
}

/// How often `STATUS=` is refreshed when systemd set no watchdog.
const STATUS_EVERY: std::time::Duration = std::time::Duration::from_secs(10);

/// The supervision loop: device probes, and under systemd `WATCHDOG=1`
/// and `STATUS=` from the loop's own thread, so a wedged loop stops the
/// pings and systemd restarts the service (`WatchdogSec=` in the unit).
fn supervision(wedge_after: Option<f64>) -> lightstage_daemon::service::Supervision {
    let notifier = Arc::new(lightstage_daemon::notify::Notifier::from_env());
    let every = notifier.watchdog_interval().unwrap_or(STATUS_EVERY);
    let started = std::time::Instant::now();
    let tick = move |service: &lightstage_daemon::service::DomeService| {
        if wedge_after.is_some_and(|s| started.elapsed().as_secs_f64() >= s) {
            // The test-only fault: this thread stops for good, as a loop
            // stuck on a lock would.
            log::warn(
                SOURCE,
                "supervision loop wedged on purpose (--wedge-supervision-after)",
            );
            loop {
                std::thread::park();
            }
        }
        notifier.watchdog();
        if notifier.enabled() {
            notifier.status(&service.status_line());
        }
    };
    lightstage_daemon::service::Supervision {
        probe_every: HEALTH_REFRESH,
        tick: Some((every, Arc::new(tick))),
    }
}
