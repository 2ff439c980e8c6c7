//! GenICam SwissKnife / Converter formulas: a small expression evaluator.
//!
//! Operators by precedence (lowest first): `?:`, `||`, `&&`, `|`, `^`, `&`,
//! `=` `<>`, `<` `<=` `>` `>=`, `<<` `>>`, `+` `-`, `*` `/` `%`, `**`,
//! unary `-` `~` `!`; functions ABS, SQRT, TRUNC, FLOOR, CEIL, ROUND, SGN,
//! NEG; constants PI, E. Values are f64; bit operators work on the i64 value.

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FormulaError {
    #[error("formula `{formula}`: unexpected `{found}` at byte {at}")]
    Syntax {
        formula: String,
        found: String,
        at: usize,
    },
    #[error("formula `{formula}`: unknown variable or function `{name}`")]
    UnknownName { formula: String, name: String },
    #[error("formula `{formula}` nests deeper than {max} levels")]
    TooDeep { formula: String, max: usize },
}

const MAX_DEPTH: usize = 64;

/// Evaluates `formula`; `lookup` resolves variable names. In `integer` mode
/// (IntSwissKnife, IntConverter) division truncates.
pub fn evaluate(
    formula: &str,
    integer: bool,
    lookup: &mut dyn FnMut(&str) -> Option<f64>,
) -> Result<f64, FormulaError> {
    let mut p = Parser {
        src: formula,
        bytes: formula.as_bytes(),
        pos: 0,
        integer,
        lookup,
        depth: 0,
    };
    let v = p.ternary()?;
    p.skip_ws();
    if p.pos != p.bytes.len() {
        return Err(p.syntax());
    }
    Ok(v)
}

struct Parser<'a, 'l> {
    src: &'a str,
    bytes: &'a [u8],
    pos: usize,
    integer: bool,
    lookup: &'l mut dyn FnMut(&str) -> Option<f64>,
    depth: usize,
}

fn int(v: f64) -> i64 {
    v as i64
}
fn truth(b: bool) -> f64 {
    if b { 1.0 } else { 0.0 }
}

impl Parser<'_, '_> {
    fn syntax(&self) -> FormulaError {
        let found = self.src[self.pos.min(self.src.len())..]
            .chars()
            .next()
            .map(|c| c.to_string())
            .unwrap_or_else(|| "end".into());
        FormulaError::Syntax {
            formula: self.src.into(),
            found,
            at: self.pos,
        }
    }
    fn skip_ws(&mut self) {
        while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
    }
    fn eat(&mut self, op: &str) -> bool {
        self.skip_ws();
        if self.src[self.pos..].starts_with(op) {
            self.pos += op.len();
            true
        } else {
            false
        }
    }
    /// Eats `op` unless it is the start of a longer operator in `not`.
    fn eat_not(&mut self, op: &str, not: &[&str]) -> bool {
        self.skip_ws();
        let rest = &self.src[self.pos..];
        if not.iter().any(|n| rest.starts_with(n)) {
            return false;
        }
        self.eat(op)
    }
    fn enter(&mut self) -> Result<(), FormulaError> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return Err(FormulaError::TooDeep {
                formula: self.src.into(),
                max: MAX_DEPTH,
            });
        }
        Ok(())
    }
    fn ternary(&mut self) -> Result<f64, FormulaError> {
        self.enter()?;
        let c = self.or()?;
        let v = if self.eat("?") {
            let a = self.ternary()?;
            if !self.eat(":") {
                return Err(self.syntax());
            }
            let b = self.ternary()?;
            if c != 0.0 { a } else { b }
        } else {
            c
        };
        self.depth -= 1;
        Ok(v)
    }
    fn or(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.and()?;
        while self.eat("||") {
            let r = self.and()?;
            v = truth(v != 0.0 || r != 0.0);
        }
        Ok(v)
    }
    fn and(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.bit_or()?;
        while self.eat("&&") {
            let r = self.bit_or()?;
            v = truth(v != 0.0 && r != 0.0);
        }
        Ok(v)
    }
    fn bit_or(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.bit_xor()?;
        while self.eat_not("|", &["||"]) {
            let r = self.bit_xor()?;
            v = (int(v) | int(r)) as f64;
        }
        Ok(v)
    }
    fn bit_xor(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.bit_and()?;
        while self.eat("^") {
            let r = self.bit_and()?;
            v = (int(v) ^ int(r)) as f64;
        }
        Ok(v)
    }
    fn bit_and(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.equality()?;
        while self.eat_not("&", &["&&"]) {
            let r = self.equality()?;
            v = (int(v) & int(r)) as f64;
        }
        Ok(v)
    }
    fn equality(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.relational()?;
        loop {
            if self.eat("<>") {
                let r = self.relational()?;
                v = truth(v != r);
            } else if self.eat("=") {
                let r = self.relational()?;
                v = truth(v == r);
            } else {
                return Ok(v);
            }
        }
    }
    fn relational(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.shift()?;
        loop {
            if self.eat("<=") {
                let r = self.shift()?;
                v = truth(v <= r);
            } else if self.eat(">=") {
                let r = self.shift()?;
                v = truth(v >= r);
            } else if self.eat_not("<", &["<<", "<>"]) {
                let r = self.shift()?;
                v = truth(v < r);
            } else if self.eat_not(">", &[">>"]) {
                let r = self.shift()?;
                v = truth(v > r);
            } else {
                return Ok(v);
            }
        }
    }
    fn shift(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.additive()?;
        loop {
            if self.eat("<<") {
                let r = self.additive()?;
                v = int(v).checked_shl(int(r) as u32).unwrap_or(0) as f64;
            } else if self.eat(">>") {
                let r = self.additive()?;
                v = int(v).checked_shr(int(r) as u32).unwrap_or(0) as f64;
            } else {
                return Ok(v);
            }
        }
    }
    fn additive(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.term()?;
        loop {
            if self.eat("+") {
                v += self.term()?;
            } else if self.eat("-") {
                v -= self.term()?;
            } else {
                return Ok(v);
            }
        }
    }
    fn term(&mut self) -> Result<f64, FormulaError> {
        let mut v = self.power()?;
        loop {
            if self.eat_not("*", &["**"]) {
                v *= self.power()?;
            } else if self.eat("/") {
                let r = self.power()?;
                v = if self.integer {
                    int(v).checked_div(int(r)).unwrap_or(0) as f64
                } else {
                    v / r
                };
            } else if self.eat("%") {
                let r = self.power()?;
                v = int(v).checked_rem(int(r)).unwrap_or(0) as f64;
            } else {
                return Ok(v);
            }
        }
    }
    fn power(&mut self) -> Result<f64, FormulaError> {
        let base = self.unary()?;
        if self.eat("**") {
            self.enter()?;
            let e = self.power()?;
            self.depth -= 1;
            return Ok(base.powf(e));
        }
        Ok(base)
    }
    fn unary(&mut self) -> Result<f64, FormulaError> {
        self.enter()?;
        let v = if self.eat("-") {
            -self.unary()?
        } else if self.eat("+") {
            self.unary()?
        } else if self.eat("~") {
            (!int(self.unary()?)) as f64
        } else if self.eat("!") {
            truth(self.unary()? == 0.0)
        } else {
            self.primary()?
        };
        self.depth -= 1;
        Ok(v)
    }
    fn primary(&mut self) -> Result<f64, FormulaError> {
        self.skip_ws();
        if self.eat("(") {
            let v = self.ternary()?;
            if !self.eat(")") {
                return Err(self.syntax());
            }
            return Ok(v);
        }
        let start = self.pos;
        let b = self.bytes.get(self.pos).copied().unwrap_or(0);
        if b.is_ascii_digit() || b == b'.' {
            if self.src[start..].starts_with("0x") || self.src[start..].starts_with("0X") {
                self.pos += 2;
                while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_hexdigit() {
                    self.pos += 1;
                }
                return i64::from_str_radix(&self.src[start + 2..self.pos], 16)
                    .map(|v| v as f64)
                    .map_err(|_| self.syntax());
            }
            while self.pos < self.bytes.len()
                && (self.bytes[self.pos].is_ascii_digit() || self.bytes[self.pos] == b'.')
            {
                self.pos += 1;
            }
            if self.pos < self.bytes.len() && matches!(self.bytes[self.pos], b'e' | b'E') {
                let save = self.pos;
                self.pos += 1;
                if self.pos < self.bytes.len() && matches!(self.bytes[self.pos], b'+' | b'-') {
                    self.pos += 1;
                }
                let digits = self.pos;
                while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_digit() {
                    self.pos += 1;
                }
                if digits == self.pos {
                    self.pos = save;
                }
            }
            return self.src[start..self.pos].parse().map_err(|_| self.syntax());
        }
        if b.is_ascii_alphabetic() || b == b'_' {
            while self.pos < self.bytes.len()
                && (self.bytes[self.pos].is_ascii_alphanumeric()
                    || matches!(self.bytes[self.pos], b'_' | b'.'))
            {
                self.pos += 1;
            }
            let name = &self.src[start..self.pos];
            if self.eat("(") {
                let a = self.ternary()?;
                if !self.eat(")") {
                    return Err(self.syntax());
                }
                return Ok(match name.to_ascii_uppercase().as_str() {
                    "ABS" => a.abs(),
                    "SQRT" => a.sqrt(),
                    "TRUNC" => a.trunc(),
                    "FLOOR" => a.floor(),
                    "CEIL" => a.ceil(),
                    "ROUND" => a.round(),
                    "SGN" => a.signum(),
                    "NEG" => -a,
                    "LN" => a.ln(),
                    "LG" => a.log10(),
                    "EXP" => a.exp(),
                    _ => {
                        return Err(FormulaError::UnknownName {
                            formula: self.src.into(),
                            name: name.into(),
                        });
                    }
                });
            }
            if let Some(v) = (self.lookup)(name) {
                return Ok(v);
            }
            return match name {
                "PI" => Ok(std::f64::consts::PI),
                "E" => Ok(std::f64::consts::E),
                _ => Err(FormulaError::UnknownName {
                    formula: self.src.into(),
                    name: name.into(),
                }),
            };
        }
        Err(self.syntax())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eval(f: &str) -> Result<f64, FormulaError> {
        evaluate(f, true, &mut |n| match n {
            "WIDTH" => Some(512.0),
            "PIXELFORMAT" => Some(f64::from(0x0108_0001u32)),
            _ => None,
        })
    }

    #[test]
    fn payload_size_formula_of_the_aravis_fake_camera() {
        assert_eq!(
            eval("WIDTH * 512 * ((PIXELFORMAT>>16)&0xFF) / 8"),
            Ok(262144.0)
        );
    }

    #[test]
    fn precedence_ternary_and_comparisons() {
        assert_eq!(eval("1 + 2 * 3"), Ok(7.0));
        assert_eq!(eval("(WIDTH > 100) ? 1 : 2"), Ok(1.0));
        assert_eq!(eval("2 ** 3 ** 2"), Ok(512.0));
        assert_eq!(eval("7 % 4 = 3 && 1 <> 2"), Ok(1.0));
        assert_eq!(eval("-(1 << 4) | 1"), Ok(-15.0));
    }

    #[test]
    fn errors_are_typed() {
        assert!(matches!(eval("1 +"), Err(FormulaError::Syntax { .. })));
        assert!(matches!(
            eval("NOPE"),
            Err(FormulaError::UnknownName { .. })
        ));
        let deep = "(".repeat(200) + "1" + &")".repeat(200);
        assert!(matches!(eval(&deep), Err(FormulaError::TooDeep { .. })));
    }
}
