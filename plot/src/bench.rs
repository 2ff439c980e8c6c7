//! The machine-readable line every bench prints last (`BENCH_JSON {...}`),
//! which `docs/regen-figures.sh` collects and `lightstage report benches`
//! turns into the docs' figure tables.

/// `BENCH_JSON {"bench":..,"setup":..,"figures":[{"name":..,"value":..,"unit":..}]}`.
///
/// A figure that is not finite (a timing over too short a run) is refused
/// here, naming it, rather than written as JSON no reader accepts.
pub fn summary_line<N: AsRef<str>>(bench: &str, setup: &str, figures: &[(N, f64, &str)]) -> String {
    let figures: Vec<String> = figures
        .iter()
        .map(|(name, value, unit)| {
            let name = name.as_ref();
            assert!(value.is_finite(), "{bench}: figure `{name}` is {value}");
            format!(
                r#"{{"name":{},"value":{value},"unit":{}}}"#,
                quoted(name),
                quoted(unit)
            )
        })
        .collect();
    format!(
        r#"BENCH_JSON {{"bench":{},"setup":{},"figures":[{}]}}"#,
        quoted(bench),
        quoted(setup),
        figures.join(",")
    )
}

/// A JSON string literal.
fn quoted(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 2);
    out.push('"');
    for c in text.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if u32::from(c) < 0x20 => out.push_str(&format!("\\u{:04x}", u32::from(c))),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_setups_are_escaped() {
        let line = summary_line("b", "a \"quoted\"\tsetup\\", &[("x 1", 2.5, "MB/s")]);
        assert_eq!(
            line,
            r#"BENCH_JSON {"bench":"b","setup":"a \"quoted\"\u0009setup\\","figures":[{"name":"x 1","value":2.5,"unit":"MB/s"}]}"#
        );
    }

    #[test]
    #[should_panic(expected = "figure `t` is inf")]
    fn a_figure_that_is_not_finite_is_refused() {
        summary_line("b", "s", &[("t", f64::INFINITY, "ms")]);
    }
}
