//! Text events: one event per line, `t x y p`, separated by spaces, tabs or commas; `#` starts a
//! comment. The time unit is given ([`TimeUnit`]) or detected from the first event line: a
//! decimal point or exponent means seconds (the RPG/ESIM `events.txt` convention), an integer
//! means µs. Polarity: 1/0, 1/−1, or true/false. The sensor size is given (default DAVIS346,
//! 346×260): events outside it are an error.

use std::io::{BufRead, Write};

use super::{EventIoError, EventSource};
use crate::events::{EventError, EventStream};

/// Lines per chunk.
const CHUNK_LINES: usize = 1 << 16;

/// Units of text timestamps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
pub enum TimeUnit {
    /// Seconds (decimal).
    Seconds,
    /// Microseconds (integer).
    Micros,
}

/// Streaming text reader.
pub struct TextReader<R> {
    r: R,
    unit: Option<TimeUnit>,
    width: u16,
    height: u16,
    line_no: usize,
    last_t: i64,
    index: usize,
    line: String,
    check_order: bool,
}

impl<R: BufRead> TextReader<R> {
    /// A reader; `unit` None = detect; `sensor_size` None = 346×260.
    pub fn new(r: R, unit: Option<TimeUnit>, sensor_size: Option<(u16, u16)>) -> Self {
        let (width, height) = sensor_size.unwrap_or((346, 260));
        Self { r, unit, width, height, line_no: 0, last_t: i64::MIN, index: 0, line: String::new(), check_order: true }
    }

    /// Hands out the lines in file order without refusing a time that goes backwards (the
    /// caller sorts, [`super::read_counted`]).
    pub fn unordered(mut self) -> Self {
        self.check_order = false;
        self
    }

    fn parse_line(&mut self, out: &mut EventStream) -> Result<(), EventIoError> {
        let line = self.line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            return Ok(());
        }
        let err = |what: String| EventIoError::Text { line: self.line_no, what };
        let mut it = line.split(|c: char| c.is_whitespace() || c == ',').filter(|s| !s.is_empty());
        let (Some(ts), Some(xs), Some(ys), Some(ps), None) = (it.next(), it.next(), it.next(), it.next(), it.next()) else {
            return Err(err(format!("expected 4 fields `t x y p`, got `{line}`")));
        };
        let unit = *self.unit.get_or_insert(if ts.contains(['.', 'e', 'E']) { TimeUnit::Seconds } else { TimeUnit::Micros });
        let t = match unit {
            TimeUnit::Micros => ts.parse::<i64>().map_err(|_| err(format!("time `{ts}` is not an integer (µs)")))?,
            TimeUnit::Seconds => {
                let s: f64 = ts.parse().map_err(|_| err(format!("time `{ts}` is not a number (s)")))?;
                let us = (s * 1e6).round();
                if !us.is_finite() || us.abs() > 9.2e18 {
                    return Err(err(format!("time `{ts}` is out of range")));
                }
                us as i64
            }
        };
        let coord = |s: &str, what: &str| s.parse::<u16>().map_err(|_| err(format!("{what} `{s}` is not a pixel index")));
        let (x, y) = (coord(xs, "x")?, coord(ys, "y")?);
        let p = match ps {
            "1" | "+1" | "true" | "True" => true,
            "0" | "-1" | "false" | "False" => false,
            _ => return Err(err(format!("polarity `{ps}` (expected 1/0, 1/-1 or true/false)"))),
        };
        if x >= self.width || y >= self.height {
            return Err(
                EventError::OutOfBounds { index: self.index, x: x as i64, y: y as i64, width: self.width, height: self.height }.into()
            );
        }
        if t < self.last_t && self.check_order {
            return Err(EventError::NotSorted { index: self.index, t, previous: self.last_t }.into());
        }
        self.last_t = t;
        self.index += 1;
        out.push(t, x, y, p);
        Ok(())
    }
}

impl<R: BufRead> EventSource for TextReader<R> {
    fn sensor_size(&self) -> (u16, u16) {
        (self.width, self.height)
    }

    fn next_chunk(&mut self) -> Result<Option<EventStream>, EventIoError> {
        let mut out = EventStream::new(self.width, self.height);
        for _ in 0..CHUNK_LINES {
            self.line.clear();
            let n = self.r.read_line(&mut self.line).map_err(|e| EventIoError::Text { line: self.line_no + 1, what: e.to_string() })?;
            if n == 0 {
                break;
            }
            self.line_no += 1;
            self.parse_line(&mut out)?;
        }
        Ok((!out.is_empty()).then_some(out))
    }
}

/// Writes `t x y p` lines, t in µs, p 1/0, with a `#` header naming the sensor.
pub fn write(w: &mut impl Write, s: &EventStream) -> Result<(), EventIoError> {
    writeln!(w, "# t_us x y p (sensor {}x{})", s.width, s.height)?;
    for i in 0..s.len() {
        writeln!(w, "{} {} {} {}", s.t[i], s.x[i], s.y[i], s.p[i] as u8)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str, unit: Option<TimeUnit>) -> Result<EventStream, EventIoError> {
        let mut r = TextReader::new(text.as_bytes(), unit, Some((10, 10)));
        super::super::read_all(&mut r)
    }

    #[test]
    fn units_are_detected_and_separators_accepted() {
        let s = read("# comment\n0.000010 1 2 1\n0.5,3,4,-1 # trailing comment\n\n1.5e0\t5 6 0\n", None).unwrap();
        assert_eq!((s.t, s.x, s.p), (vec![10, 500_000, 1_500_000], vec![1, 3, 5], vec![true, false, false]));
        assert!(read("0.000010 1 2 1\n0.5,3,4,-1\n1e-3 5 6 0\n", None).is_err(), "1 ms after 0.5 s is out of order");
        let s = read("10 1 2 1\n20 3 4 0\n", None).unwrap();
        assert_eq!((s.t, s.p), (vec![10, 20], vec![true, false]));
        let s = read("10 1 2 1\n", Some(TimeUnit::Seconds)).unwrap();
        assert_eq!(s.t, vec![10_000_000]);
    }

    #[test]
    fn bad_lines_name_their_line_number() {
        let e = read("10 1 2 1\n20 1 2\n", None).unwrap_err();
        assert!(matches!(e, EventIoError::Text { line: 2, .. }), "{e:?}");
        let e = read("10 1 2 1\n20 x 2 1\n", None).unwrap_err();
        assert!(matches!(e, EventIoError::Text { line: 2, .. }));
        let e = read("10 1 2 7\n", None).unwrap_err();
        assert!(matches!(e, EventIoError::Text { line: 1, .. }));
        let e = read("10 11 2 1\n", None).unwrap_err();
        assert!(matches!(e, EventIoError::Stream(EventError::OutOfBounds { x: 11, .. })));
        let e = read("10 1 2 1\n5 1 2 1\n", None).unwrap_err();
        assert!(matches!(e, EventIoError::Stream(EventError::NotSorted { index: 1, .. })));
    }

    #[test]
    fn written_text_reads_back() {
        let s = EventStream::from_columns(vec![1, 2, 3], vec![0, 9, 4], vec![9, 0, 4], vec![true, false, true], 10, 10).unwrap();
        let mut b = Vec::new();
        write(&mut b, &s).unwrap();
        assert_eq!(read(std::str::from_utf8(&b).unwrap(), None).unwrap(), s);
    }
}
