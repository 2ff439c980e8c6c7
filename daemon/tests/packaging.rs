//! The Debian package (docs/packaging.md): the udev rules, sysctl, modprobe
//! and tmpfiles snippets it ships parse and cover what the drivers ask for,
//! and the package itself, built by `packaging/build-deb.sh` from this
//! test's own binary, installs into a throwaway root where
//! `tests/packaging/check-deb.sh` checks its units, accounts, binary, man
//! pages and completions.
//!
//! The install test needs root, dpkg, systemd-analyze, groff, man and the
//! cargo-deb that `tests/packaging/install-cargo-deb.sh` caches: without
//! them it prints why and skips, unless `CI` is set, where it fails.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// A parser for the udev rule syntax (udev(7)) the package's rules use:
/// `KEY[{attr}] OP "value"` pairs separated by commas, one rule per line,
/// backslash-newline continuations, `#` comments. Debian 12's udevadm has
/// no `verify`, and udev is not installed on CI, so the rules are checked
/// here: an unknown key, an operator the key does not take, a missing or
/// unexpected `{attr}`, an unterminated value or a missing comma is an
/// error naming the line.
mod udev {
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Op {
        Match,
        NoMatch,
        Assign,
        Add,
        Remove,
        AssignFinal,
    }

    impl Op {
        fn text(self) -> &'static str {
            match self {
                Op::Match => "==",
                Op::NoMatch => "!=",
                Op::Assign => "=",
                Op::Add => "+=",
                Op::Remove => "-=",
                Op::AssignFinal => ":=",
            }
        }
    }

    #[derive(Debug, Clone, PartialEq, Eq)]
    pub struct Pair {
        pub key: String,
        pub attr: Option<String>,
        pub op: Op,
        pub value: String,
    }

    #[derive(Debug, Clone, PartialEq, Eq)]
    pub struct Rule {
        /// The first physical line of the rule, from 1.
        pub line: usize,
        pub pairs: Vec<Pair>,
    }

    impl Rule {
        /// The value of the pair `key[{attr}] op`, if the rule has one.
        pub fn value(&self, key: &str, attr: Option<&str>, op: Op) -> Option<&str> {
            self.pairs
                .iter()
                .find(|p| p.key == key && p.attr.as_deref() == attr && p.op == op)
                .map(|p| p.value.as_str())
        }
    }

    #[derive(Debug, Clone, PartialEq, Eq)]
    pub struct Error {
        pub line: usize,
        pub reason: String,
    }

    impl std::fmt::Display for Error {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "line {}: {}", self.line, self.reason)
        }
    }

    #[derive(Clone, Copy, PartialEq, Eq)]
    enum Attr {
        None,
        Required,
        Optional,
    }

    const MATCH: &[Op] = &[Op::Match, Op::NoMatch];
    const ASSIGN: &[Op] = &[Op::Assign, Op::AssignFinal];
    const LIST: &[Op] = &[Op::Assign, Op::Add, Op::Remove, Op::AssignFinal];
    const BOTH: &[Op] = &[Op::Match, Op::NoMatch, Op::Assign, Op::Add, Op::AssignFinal];

    /// Every key udev(7) documents, whether it takes `{attr}`, and the
    /// operators it takes.
    fn key_spec(key: &str) -> Option<(Attr, &'static [Op])> {
        Some(match key {
            "ACTION" | "DEVPATH" | "KERNEL" | "SUBSYSTEM" | "DRIVER" | "KERNELS" | "SUBSYSTEMS"
            | "DRIVERS" | "TAGS" | "RESULT" => (Attr::None, MATCH),
            "ATTRS" | "CONST" => (Attr::Required, MATCH),
            "TEST" => (Attr::Optional, MATCH),
            "ATTR" | "SYSCTL" => (Attr::Required, &[Op::Match, Op::NoMatch, Op::Assign]),
            "ENV" => (Attr::Required, BOTH),
            "NAME" | "SYMLINK" | "TAG" => (Attr::None, BOTH),
            "OWNER" | "GROUP" | "MODE" => (Attr::None, ASSIGN),
            "RUN" => (Attr::Optional, LIST),
            "PROGRAM" => (Attr::None, &[Op::Match, Op::NoMatch, Op::Assign]),
            "IMPORT" => (Attr::Required, &[Op::Match, Op::NoMatch, Op::Assign]),
            "LABEL" | "GOTO" => (Attr::None, &[Op::Assign]),
            "OPTIONS" => (Attr::None, &[Op::Assign, Op::Add, Op::AssignFinal]),
            "SECLABEL" => (Attr::Required, &[Op::Assign, Op::Add, Op::AssignFinal]),
            _ => return None,
        })
    }

    /// Parses a rules file; each rule keeps the line it started on.
    pub fn parse(text: &str) -> Result<Vec<Rule>, Error> {
        let mut rules = Vec::new();
        let mut lines = text.lines().enumerate();
        while let Some((index, first)) = lines.next() {
            let line = index + 1;
            let mut logical = String::new();
            let mut current = first;
            // A trailing backslash joins the next physical line.
            while let Some(stripped) = current.trim_end().strip_suffix('\\') {
                logical.push_str(stripped);
                logical.push(' ');
                current = match lines.next() {
                    Some((_, next)) => next,
                    None => {
                        return Err(Error {
                            line,
                            reason: "line continuation at the end of the file".into(),
                        });
                    }
                };
            }
            logical.push_str(current);
            let trimmed = logical.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let pairs = parse_rule(trimmed).map_err(|reason| Error { line, reason })?;
            rules.push(Rule { line, pairs });
        }
        Ok(rules)
    }

    fn parse_rule(text: &str) -> Result<Vec<Pair>, String> {
        let mut pairs = Vec::new();
        let mut rest = text;
        loop {
            let (pair, after) = parse_pair(rest.trim_start())?;
            pairs.push(pair);
            let after = after.trim_start();
            if after.is_empty() {
                return Ok(pairs);
            }
            rest = after.strip_prefix(',').ok_or_else(|| {
                format!(
                    "expected `,` after {}, found `{}`",
                    describe(pairs.last().unwrap()),
                    first_word(after)
                )
            })?;
            if rest.trim().is_empty() {
                return Err("a trailing `,` with no pair after it".into());
            }
        }
    }

    fn describe(pair: &Pair) -> String {
        match &pair.attr {
            Some(attr) => format!("{}{{{attr}}}{}", pair.key, pair.op.text()),
            None => format!("{}{}", pair.key, pair.op.text()),
        }
    }

    fn first_word(text: &str) -> &str {
        text.split_whitespace().next().unwrap_or(text)
    }

    fn parse_pair(text: &str) -> Result<(Pair, &str), String> {
        let key_len = text
            .find(|c: char| !(c.is_ascii_uppercase() || c == '_'))
            .unwrap_or(text.len());
        let key = &text[..key_len];
        if key.is_empty() {
            return Err(format!("expected a key, found `{}`", first_word(text)));
        }
        let (attr_spec, ops) = key_spec(key).ok_or_else(|| format!("unknown key `{key}`"))?;
        let mut rest = &text[key_len..];
        let attr = match rest.strip_prefix('{') {
            Some(inner) => {
                let end = inner
                    .find('}')
                    .ok_or_else(|| format!("`{key}{{` has no closing `}}`"))?;
                if end == 0 {
                    return Err(format!("`{key}{{}}` names no attribute"));
                }
                rest = &inner[end + 1..];
                Some(inner[..end].to_owned())
            }
            None => None,
        };
        match (attr_spec, &attr) {
            (Attr::None, Some(a)) => {
                return Err(format!("`{key}` takes no {{attribute}}, got {{{a}}}"));
            }
            (Attr::Required, None) => return Err(format!("`{key}` needs an {{attribute}}")),
            _ => {}
        }
        let rest_trim = rest.trim_start();
        let (op, after_op) = [
            ("==", Op::Match),
            ("!=", Op::NoMatch),
            ("+=", Op::Add),
            ("-=", Op::Remove),
            (":=", Op::AssignFinal),
            ("=", Op::Assign),
        ]
        .into_iter()
        .find_map(|(t, op)| rest_trim.strip_prefix(t).map(|r| (op, r)))
        .ok_or_else(|| {
            format!(
                "`{key}` is followed by `{}`, not an operator",
                first_word(rest_trim)
            )
        })?;
        // `=~`, `===` and the like are no operator udev knows.
        if after_op.starts_with(['=', '~', '!', '<', '>', '+', ':']) {
            return Err(format!(
                "`{key}` is followed by `{}`, not an operator",
                first_word(rest_trim)
            ));
        }
        if !ops.contains(&op) {
            let allowed: Vec<&str> = ops.iter().map(|o| o.text()).collect();
            return Err(format!(
                "`{key}` does not take `{}` (it takes {})",
                op.text(),
                allowed.join(" ")
            ));
        }
        let (value, after) = parse_value(key, after_op.trim_start())?;
        if key == "MODE" && !(value.len() >= 3 && value.chars().all(|c| c.is_digit(8))) {
            return Err(format!("MODE=\"{value}\" is not an octal mode"));
        }
        Ok((
            Pair {
                key: key.to_owned(),
                attr,
                op,
                value,
            },
            after,
        ))
    }

    /// A double-quoted value; `\"` and `\\` escape.
    fn parse_value<'a>(key: &str, text: &'a str) -> Result<(String, &'a str), String> {
        let body = text
            .strip_prefix('"')
            .ok_or_else(|| format!("the value of `{key}` is not double-quoted"))?;
        let mut value = String::new();
        let mut chars = body.char_indices();
        while let Some((i, c)) = chars.next() {
            match c {
                '"' => return Ok((value, &body[i + 1..])),
                '\\' => match chars.next() {
                    Some((_, e)) => {
                        if e != '"' && e != '\\' {
                            value.push('\\');
                        }
                        value.push(e);
                    }
                    None => break,
                },
                _ => value.push(c),
            }
        }
        Err(format!("the value of `{key}` has no closing `\"`"))
    }
}

/// `key = value` lines (sysctl.d(5)): `#` and `;` comments, and a leading
/// `-` (ignore a failure to set it), which is kept off the key.
fn parse_sysctl(text: &str) -> Result<Vec<(String, String)>, String> {
    let mut settings = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        let (key, value) = line
            .split_once('=')
            .ok_or_else(|| format!("line {}: `{line}` is not key = value", index + 1))?;
        let key = key.trim().trim_start_matches('-');
        let valid_key = !key.is_empty()
            && key
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "._-/*".contains(c));
        if !valid_key || value.trim().is_empty() {
            return Err(format!("line {}: `{line}` is not key = value", index + 1));
        }
        settings.push((key.to_owned(), value.trim().to_owned()));
    }
    Ok(settings)
}

/// modprobe.d(5) `options MODULE name=value...` lines; any other command
/// is refused (the package ships none).
fn parse_modprobe_options(text: &str) -> Result<Vec<(String, String, String)>, String> {
    let mut options = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_whitespace();
        let (Some("options"), Some(module)) = (words.next(), words.next()) else {
            return Err(format!(
                "line {}: `{line}` is not `options MODULE name=value`",
                index + 1
            ));
        };
        let mut any = false;
        for word in words {
            let (name, value) = word
                .split_once('=')
                .filter(|(n, v)| !n.is_empty() && !v.is_empty())
                .ok_or_else(|| format!("line {}: `{word}` is not name=value", index + 1))?;
            options.push((module.to_owned(), name.to_owned(), value.to_owned()));
            any = true;
        }
        if !any {
            return Err(format!(
                "line {}: `options {module}` sets nothing",
                index + 1
            ));
        }
    }
    Ok(options)
}

/// tmpfiles.d(5) lines: type, path, mode, user, group, age, argument.
fn parse_tmpfiles(text: &str) -> Result<Vec<Vec<String>>, String> {
    let mut entries = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<String> = line.split_whitespace().map(str::to_owned).collect();
        if fields.len() < 2 || !fields[1].starts_with('/') {
            return Err(format!("line {}: `{line}` is not TYPE PATH ...", index + 1));
        }
        entries.push(fields);
    }
    Ok(entries)
}

fn check_udev(source: &str, broken: &str, reason: &str) {
    let err = udev::parse(&format!("# a comment\n\n{source}\n{broken}\n"))
        .expect_err(&format!("`{broken}` must be refused"));
    assert_eq!(err.line, 4, "the error names the broken rule's line: {err}");
    assert!(
        err.reason.contains(reason),
        "`{broken}`: expected a reason containing `{reason}`, got `{}`",
        err.reason
    );
}

#[test]
fn udev_parser_reads_pairs_operators_attributes_and_continuations() {
    let text = "# comment\n\
        SUBSYSTEM==\"usb\", ATTRS{idVendor}!=\"0403|10c4\", \\\n\
        \x20 ENV{ID_X}=\"a \\\"quoted\\\" b\",GROUP:=\"lightstage\" , MODE=\"0660\", TAG+=\"uaccess\"\n\
        \n\
        KERNEL==\"ttyACM[0-9]*\", RUN{builtin}+=\"kmod load x\"\n";
    let rules = udev::parse(text).unwrap();
    assert_eq!(rules.len(), 2);
    assert_eq!(rules[0].line, 2);
    assert_eq!(rules[1].line, 5);
    let first: Vec<(String, Option<String>, udev::Op, String)> = rules[0]
        .pairs
        .iter()
        .map(|p| (p.key.clone(), p.attr.clone(), p.op, p.value.clone()))
        .collect();
    use udev::Op::*;
    let s = |v: &str| v.to_owned();
    assert_eq!(
        first,
        vec![
            (s("SUBSYSTEM"), None, Match, s("usb")),
            (s("ATTRS"), Some(s("idVendor")), NoMatch, s("0403|10c4")),
            (s("ENV"), Some(s("ID_X")), Assign, s("a \"quoted\" b")),
            (s("GROUP"), None, AssignFinal, s("lightstage")),
            (s("MODE"), None, Assign, s("0660")),
            (s("TAG"), None, Add, s("uaccess")),
        ]
    );
    assert_eq!(
        rules[1].value("RUN", Some("builtin"), Add),
        Some("kmod load x")
    );
}

#[test]
fn udev_parser_refuses_broken_rules_naming_the_line_and_the_fault() {
    let good = "SUBSYSTEM==\"tty\", GROUP=\"lightstage\"";
    let cases = [
        (
            "SUBSYSTEM==\"tty\", GRUOP=\"lightstage\"",
            "unknown key `GRUOP`",
        ),
        ("SUBSYSTEM=\"tty\"", "`SUBSYSTEM` does not take `=`"),
        ("GROUP==\"lightstage\"", "`GROUP` does not take `==`"),
        ("KERNEL=~\"tty\"", "not an operator"),
        ("ATTRS==\"0403\"", "`ATTRS` needs an {attribute}"),
        ("KERNEL{x}==\"tty\"", "`KERNEL` takes no {attribute}"),
        ("ATTRS{idVendor==\"0403\"", "has no closing `}`"),
        ("SUBSYSTEM==tty", "not double-quoted"),
        ("SUBSYSTEM==\"tty, GROUP=\"x\"", "expected `,`"),
        (
            "SUBSYSTEM==\"tty\" GROUP=\"x\"",
            "expected `,` after SUBSYSTEM==",
        ),
        ("SUBSYSTEM==\"tty\", MODE=\"rw\"", "not an octal mode"),
        ("SUBSYSTEM==\"tty\",", "trailing `,`"),
        ("subsystem==\"tty\"", "expected a key"),
        ("SUBSYSTEM==\"tty", "no closing `\"`"),
    ];
    for (broken, reason) in cases {
        check_udev(good, broken, reason);
    }
    // The shipped file with a comma missing in its last rule is refused: the parser
    // reads the whole file, not only its first rule.
    let shipped = read(&repo().join("packaging/udev/60-lightstage.rules"));
    let last_group = shipped
        .rfind("GROUP=\"lightstage\",")
        .expect("the shipped rules set GROUP");
    let mut broken = shipped.clone();
    broken.replace_range(last_group..last_group + 19, "GROUP=\"lightstage\" ");
    let err = udev::parse(&broken).expect_err("a missing comma in the shipped rules");
    assert!(err.reason.contains("expected `,` after GROUP="), "{err}");
    let last_rule = udev::parse(&shipped).unwrap().last().unwrap().line;
    assert!(
        err.line == last_rule,
        "{err}: the last rule starts on line {last_rule}"
    );
    let err = udev::parse(&format!("{shipped}SUBSYSTEM==\"usb\", \\\n")).unwrap_err();
    assert!(err.reason.contains("continuation at the end"), "{err}");
}

/// Every rule of the shipped file gives its devices to `lightstage`
/// (0660), and the three kinds the rig has are covered with the ids the
/// drivers use.
fn check_udev_rules(text: &str) {
    use udev::Op::{Assign, Match};
    let rules = udev::parse(text).unwrap_or_else(|e| panic!("60-lightstage.rules: {e}"));
    assert!(!rules.is_empty());
    for rule in &rules {
        assert_eq!(
            rule.value("GROUP", None, Assign),
            Some("lightstage"),
            "line {}",
            rule.line
        );
        assert_eq!(
            rule.value("MODE", None, Assign),
            Some("0660"),
            "line {}",
            rule.line
        );
    }
    let by_subsystem = |s: &str| -> Vec<&udev::Rule> {
        rules
            .iter()
            .filter(|r| r.value("SUBSYSTEM", None, Match) == Some(s))
            .collect()
    };
    // The sync generator's default VID:PID, as drivers/src/uri.rs spells it.
    let hid = "hid://16c0:05df"
        .parse::<lightstage_drivers::uri::DeviceUri>()
        .unwrap();
    let lightstage_drivers::uri::DeviceUri::Hid { vid, pid, .. } = hid else {
        panic!("hid:// parses as a HID URI");
    };
    let hidraw = by_subsystem("hidraw");
    assert_eq!(hidraw.len(), 1);
    assert_eq!(
        hidraw[0].value("ATTRS", Some("idVendor"), Match),
        Some(format!("{vid:04x}").as_str())
    );
    assert_eq!(
        hidraw[0].value("ATTRS", Some("idProduct"), Match),
        Some(format!("{pid:04x}").as_str())
    );
    // LED buses: the calibration's serial:///dev/ttyUSB0 and ttyACM ports.
    let kernels: Vec<&str> = by_subsystem("tty")
        .iter()
        .filter_map(|r| r.value("KERNEL", None, Match))
        .collect();
    assert_eq!(kernels, ["ttyUSB[0-9]*", "ttyACM[0-9]*"]);
    // USB3 Vision: the control interface class the driver looks for.
    use lightstage_drivers::u3v::backend::{
        U3V_INTERFACE_CLASS, U3V_INTERFACE_SUBCLASS, U3V_PROTOCOL_CONTROL,
    };
    let usb = by_subsystem("usb");
    assert_eq!(usb.len(), 1);
    let interfaces = format!(
        "*:{U3V_INTERFACE_CLASS:02x}{U3V_INTERFACE_SUBCLASS:02x}{U3V_PROTOCOL_CONTROL:02x}:*"
    );
    assert_eq!(
        usb[0].value("ENV", Some("ID_USB_INTERFACES"), Match),
        Some(interfaces.as_str())
    );
    assert_eq!(
        usb[0].value("ENV", Some("DEVTYPE"), Match),
        Some("usb_device")
    );
}

#[test]
fn shipped_udev_rules_give_the_rig_devices_to_the_lightstage_group() {
    check_udev_rules(&read(&repo().join("packaging/udev/60-lightstage.rules")));
}

/// The largest socket receive buffer the daemon's GigE paths ask for. Every
/// `set_recv_buffer` call in the daemon must pass one of the named
/// constants, so that a new size cannot slip past the sysctl unchecked.
fn largest_recv_buffer_bytes() -> u64 {
    use lightstage_capture::cameras::{GIGE_RECV_BUFFER_BYTES, GRAB_RECV_BUFFER_BYTES};
    for file in ["daemon/src/commands/camera.rs", "capture/src/cameras.rs"] {
        let text = read(&repo().join(file));
        let calls: Vec<&str> = text
            .split("set_recv_buffer(")
            .skip(1)
            .map(|call| call[..call.find(')').unwrap()].trim())
            .collect();
        assert!(
            !calls.is_empty(),
            "{file} no longer calls set_recv_buffer; update this test"
        );
        for arg in calls {
            assert!(
                arg.ends_with("GIGE_RECV_BUFFER_BYTES") || arg.ends_with("GRAB_RECV_BUFFER_BYTES"),
                "{file}: set_recv_buffer({arg}) is not one of the named sizes; name it in capture::cameras"
            );
        }
    }
    GIGE_RECV_BUFFER_BYTES.max(GRAB_RECV_BUFFER_BYTES) as u64
}

/// The sysctl, modprobe and tmpfiles files: they parse, name real keys,
/// and their figures cover what the drivers ask for.
fn check_kernel_settings(sysctl: &str, modprobe: &str, tmpfiles: &str) {
    let settings = parse_sysctl(sysctl).unwrap();
    assert_eq!(settings.len(), 1, "{settings:?}");
    let (key, value) = &settings[0];
    assert_eq!(key, "net.core.rmem_max");
    // The key is one this kernel has.
    assert!(Path::new("/proc/sys/net/core/rmem_max").exists());
    let rmem_max: u64 = value.parse().unwrap();
    assert!(
        rmem_max >= largest_recv_buffer_bytes(),
        "rmem_max {rmem_max} is below the {} bytes the GigE stream asks for",
        largest_recv_buffer_bytes()
    );

    let options = parse_modprobe_options(modprobe).unwrap();
    assert_eq!(options.len(), 1, "{options:?}");
    let (module, name, mb) = &options[0];
    assert_eq!(
        (module.as_str(), name.as_str()),
        ("usbcore", "usbfs_memory_mb")
    );
    let usbfs_mb: u64 = mb.parse().unwrap();
    // cameras x buffers x frame bytes is held within POOL_BUDGET_BYTES (the
    // 4-buffer floor aside): e.g. 8 cameras of 2668x4096 Mono8.
    use lightstage_capture::rig::{POOL_BUDGET_BYTES, camera_buffers};
    assert!(
        usbfs_mb << 20 >= POOL_BUDGET_BYTES,
        "usbfs_memory_mb {usbfs_mb}"
    );
    let frame_bytes = 2668 * 4096;
    let pools = 8 * camera_buffers(8, frame_bytes) as u64 * frame_bytes;
    assert!(pools <= usbfs_mb << 20, "8 cameras' pools {pools} B");

    let entries = parse_tmpfiles(tmpfiles).unwrap();
    assert_eq!(entries.len(), 1, "{entries:?}");
    let entry = &entries[0];
    assert_eq!(entry[0], "w");
    assert_eq!(entry[1], "/sys/module/usbcore/parameters/usbfs_memory_mb");
    assert_eq!(entry.len(), 7, "w PATH - - - - VALUE: {entry:?}");
    assert_eq!(
        entry[6], *mb,
        "tmpfiles.d and modprobe.d set the same figure"
    );
}

#[test]
fn shipped_kernel_settings_cover_what_the_drivers_ask_for() {
    let dir = repo().join("packaging");
    check_kernel_settings(
        &read(&dir.join("sysctl/60-lightstage.conf")),
        &read(&dir.join("modprobe/lightstage.conf")),
        &read(&dir.join("tmpfiles/lightstage.conf")),
    );
}

#[test]
fn kernel_setting_parsers_refuse_malformed_lines() {
    assert!(
        parse_sysctl("net.core.rmem_max 16777216\n")
            .unwrap_err()
            .contains("line 1")
    );
    assert!(
        parse_sysctl("# c\nnet core = 1\n")
            .unwrap_err()
            .contains("line 2")
    );
    assert!(parse_sysctl("net.core.rmem_max =\n").is_err());
    assert_eq!(
        parse_sysctl("; c\n-net.core.rmem_max=5\n").unwrap(),
        [("net.core.rmem_max".to_owned(), "5".to_owned())]
    );
    assert!(parse_modprobe_options("option usbcore x=1\n").is_err());
    assert!(
        parse_modprobe_options("options usbcore\n")
            .unwrap_err()
            .contains("sets nothing")
    );
    assert!(parse_modprobe_options("options usbcore usbfs_memory_mb\n").is_err());
    assert!(parse_tmpfiles("w sys/module 1\n").is_err());
}

// ---- the package, installed into a throwaway root ----

/// Why the install test cannot run here, if it cannot.
fn missing_tools(cargo_deb: &Path) -> Option<String> {
    let uid = std::fs::metadata("/proc/self").map(|m| std::os::unix::fs::MetadataExt::uid(&m));
    if uid.ok() != Some(0) {
        return Some("needs root (dpkg --root installs files owned by the package's user)".into());
    }
    for tool in [
        "dpkg",
        "dpkg-deb",
        "systemd-analyze",
        "groff",
        "man",
        "useradd",
        "groupadd",
    ] {
        let found = Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .is_ok_and(|o| o.status.success());
        if !found {
            return Some(format!("{tool} is not installed"));
        }
    }
    if !cargo_deb.exists() {
        return Some(format!(
            "no cargo-deb at {} (tests/packaging/install-cargo-deb.sh installs it)",
            cargo_deb.display()
        ));
    }
    None
}

/// The cargo-deb `install-cargo-deb.sh` caches, or `$CARGO_DEB`.
fn cargo_deb() -> PathBuf {
    if let Some(path) = std::env::var_os("CARGO_DEB") {
        return PathBuf::from(path);
    }
    let cache = std::env::var_os("LIGHTSTAGE_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/lightstage")))
        .unwrap_or_else(|| PathBuf::from("/nonexistent"));
    let script = read(&repo().join("tests/packaging/install-cargo-deb.sh"));
    let version = script
        .lines()
        .find_map(|l| l.strip_prefix("VERSION=${CARGO_DEB_VERSION:-"))
        .and_then(|v| v.strip_suffix('}'))
        .expect("install-cargo-deb.sh names its VERSION");
    cache.join(format!("cargo-deb-{version}/bin/cargo-deb"))
}

/// The .deb of this test's own binary, built by packaging/build-deb.sh
/// without a second cargo build (or `$LIGHTSTAGE_DEB`, already built).
fn build_deb(cargo_deb: &Path, out: &Path) -> PathBuf {
    if let Some(deb) = std::env::var_os("LIGHTSTAGE_DEB") {
        return PathBuf::from(deb);
    }
    let bin = Path::new(env!("CARGO_BIN_EXE_lightstage"));
    // target/debug/lightstage: the target directory is two levels up.
    let target = bin.parent().and_then(Path::parent).unwrap();
    let output = Command::new(repo().join("packaging/build-deb.sh"))
        .env("LIGHTSTAGE_DEB_NO_BUILD", "1")
        .env("LIGHTSTAGE_DEB_PROFILE", "dev")
        .env("LIGHTSTAGE_DEB_OUT", out)
        .env("CARGO_TARGET_DIR", target)
        .env("CARGO_DEB", cargo_deb)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "packaging/build-deb.sh failed: {}{}",
        stdout,
        String::from_utf8_lossy(&output.stderr)
    );
    let deb = PathBuf::from(stdout.lines().last().expect("build-deb.sh prints the .deb"));
    assert!(
        deb.starts_with(out),
        "{} is not under {}",
        deb.display(),
        out.display()
    );
    deb
}

/// The device classes a unit lets through `DevicePolicy=closed`.
fn device_allow(unit: &str) -> Vec<(String, String)> {
    unit.lines()
        .filter_map(|l| l.trim().strip_prefix("DeviceAllow="))
        .filter_map(|v| v.split_once(' '))
        .map(|(dev, access)| (dev.to_owned(), access.trim().to_owned()))
        .collect()
}

/// Every device the rig may use is allowed read-write, and nothing else:
/// the sync generator, USB3 Vision, USB-serial adapters and the on-board
/// UARTs that `SupplementaryGroups=dialout` is there for.
fn check_unit_devices(name: &str, unit: &str) {
    assert!(
        unit.lines().any(|l| l.trim() == "DevicePolicy=closed"),
        "{name}: DevicePolicy=closed"
    );
    assert!(
        unit.lines()
            .any(|l| l.trim() == "SupplementaryGroups=dialout"),
        "{name}: SupplementaryGroups=dialout"
    );
    let mut allowed: Vec<String> = device_allow(unit)
        .into_iter()
        .map(|(dev, access)| {
            assert_eq!(access, "rw", "{name}: DeviceAllow={dev}");
            dev
        })
        .collect();
    allowed.sort();
    let mut wanted = [
        "char-hidraw",
        "char-usb_device",
        "char-ttyUSB",
        "char-ttyACM",
        "char-ttyS",
        "char-ttyAMA",
        "char-ttyTHS",
    ];
    wanted.sort_unstable();
    assert_eq!(allowed, wanted, "{name}: DeviceAllow lines");
}

#[test]
fn shipped_units_allow_the_rigs_devices_and_the_on_board_uarts() {
    for unit in ["lightstage.service", "lightstage-node@.service"] {
        check_unit_devices(unit, &read(&repo().join("packaging/systemd").join(unit)));
    }
}

/// `systemctl reload` sends SIGHUP, which rereads serve's tokens and which
/// a node logs; without the line, reload would fail and an edited tokens
/// file would need a restart (a running take's end).
#[test]
fn shipped_units_reload_with_sighup() {
    for unit in ["lightstage.service", "lightstage-node@.service"] {
        let text = read(&repo().join("packaging/systemd").join(unit));
        assert!(
            text.lines()
                .any(|l| l.trim() == "ExecReload=/bin/kill -HUP $MAINPID"),
            "{unit} has no ExecReload sending SIGHUP"
        );
    }
}

#[test]
fn a_unit_without_the_on_board_uarts_is_refused() {
    let unit = read(&repo().join("packaging/systemd/lightstage.service"));
    let without: String = unit
        .lines()
        .filter(|l| !l.contains("char-ttyAMA"))
        .map(|l| format!("{l}\n"))
        .collect();
    let refused = std::panic::catch_unwind(|| check_unit_devices("edited", &without));
    assert!(refused.is_err(), "a unit without ttyAMA passed the check");
}

#[test]
fn package_installs_into_a_throwaway_root_and_its_files_check() {
    let cargo_deb = cargo_deb();
    if let Some(why) = missing_tools(&cargo_deb) {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set, so the package test must run: {why}"
        );
        eprintln!("skipping the package test: {why}");
        return;
    }
    let work = tempfile::tempdir().unwrap();
    let deb = build_deb(&cargo_deb, &work.path().join("out"));
    let root = work.path().join("root");
    std::fs::create_dir(&root).unwrap();
    let output = Command::new(repo().join("tests/packaging/check-deb.sh"))
        .arg(&deb)
        .arg(&root)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    eprintln!("{stdout}");
    assert!(
        output.status.success(),
        "check-deb.sh: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    // Every check ran: one `ok:` line each (zsh and fish may skip).
    let oks = stdout.lines().filter(|l| l.starts_with("ok: ")).count();
    assert!(
        oks >= 7,
        "{oks} checks passed, expected at least 7:\n{stdout}"
    );

    // The installed files, not only the sources, parse and cover the rig.
    check_udev_rules(&read(
        &root.join("usr/lib/udev/rules.d/60-lightstage.rules"),
    ));
    check_kernel_settings(
        &read(&root.join("usr/lib/sysctl.d/60-lightstage.conf")),
        &read(&root.join("usr/lib/modprobe.d/lightstage.conf")),
        &read(&root.join("usr/lib/tmpfiles.d/lightstage.conf")),
    );
    // The units are the sources, installed where systemd looks.
    for unit in ["lightstage.service", "lightstage-node@.service"] {
        let installed = read(&root.join("usr/lib/systemd/system").join(unit));
        assert_eq!(
            installed,
            read(&repo().join("packaging/systemd").join(unit)),
            "{unit}"
        );
        check_unit_devices(unit, &installed);
    }
}
