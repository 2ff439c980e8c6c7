//! Where and when a report's figures were measured: the CPU count, the
//! CPU model, the load average and the UTC time, for every generated table.

/// Where and when a measurement ran.
#[derive(Debug, Clone, PartialEq)]
pub struct Machine {
    pub cpus: usize,
    pub cpu_model: String,
    /// `/proc/loadavg`'s first three fields.
    pub load_average: String,
    pub utc: String,
}

impl Machine {
    pub fn probe() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let loadavg = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        Self {
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            cpu_model: cpu_model(&cpuinfo),
            load_average: load_average(&loadavg),
            utc: utc_now(),
        }
    }

    /// One sentence for a report's preamble.
    pub fn sentence(&self) -> String {
        format!(
            "Measured {} on {} CPUs (nproc), {}, load average {} (1, 5, 15 min) at the start; \
             the machine is shared, so times carry noise from other jobs.",
            self.utc, self.cpus, self.cpu_model, self.load_average
        )
    }
}

pub fn cpu_model(cpuinfo: &str) -> String {
    cpuinfo
        .lines()
        .find_map(|l| {
            let (k, v) = l.split_once(':')?;
            (k.trim() == "model name").then(|| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

pub fn load_average(loadavg: &str) -> String {
    let v: Vec<&str> = loadavg.split_whitespace().take(3).collect();
    if v.len() == 3 {
        v.join(" ")
    } else {
        "unknown".into()
    }
}

fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    utc_from_unix(secs)
}

/// `YYYY-MM-DD HH:MM UTC` of a Unix time (the civil-from-days algorithm).
pub fn utc_from_unix(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unix_times_become_utc_dates() {
        assert_eq!(utc_from_unix(0), "1970-01-01 00:00 UTC");
        assert_eq!(utc_from_unix(951_782_400), "2000-02-29 00:00 UTC");
        assert_eq!(utc_from_unix(1_797_475_800), "2026-12-17 02:50 UTC");
    }

    #[test]
    fn the_machine_comes_from_cpuinfo_and_loadavg() {
        let info = "processor\t: 0\nmodel name\t: Test CPU @ 2.0GHz\nflags\t: x\n";
        assert_eq!(cpu_model(info), "Test CPU @ 2.0GHz");
        assert_eq!(cpu_model(""), "unknown CPU");
        assert_eq!(load_average("4.98 3.10 1.23 2/345 678\n"), "4.98 3.10 1.23");
        assert_eq!(load_average(""), "unknown");
    }
}
