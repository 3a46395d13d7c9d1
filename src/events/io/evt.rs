//! Prophesee `.raw` recordings: EVT 3.0 and EVT 2.0 (Metavision's formats).
//!
//! A text header of lines starting with `% ` (ending at `% end`, or at the first line without
//! `% `) names the format (`% evt 3.0`, `% format EVT3;height=720;width=1280`, or
//! `% format EVT2…`) and the geometry (`% geometry 1280x720` or the `format` line's
//! width/height). Then little-endian words:
//! - EVT 3.0, 16-bit, type in bits 15–12: 0x0 ADDR_Y (y = bits 10–0), 0x2 ADDR_X (x = 10–0,
//!   polarity bit 11: one event), 0x3 VECT_BASE_X (base x and polarity), 0x4 VECT_12 and 0x5
//!   VECT_8 (a validity mask: one event per set bit at base x + bit, then base x advances by 12
//!   or 8), 0x6 TIME_LOW (bits 11–0 of the time), 0x8 TIME_HIGH (bits 23–12), 0xA EXT_TRIGGER,
//!   0xE OTHERS, 0xF CONTINUED (skipped). The 24-bit time rolls over; each backwards step of
//!   TIME_HIGH adds 2²⁴ µs.
//! - EVT 2.0, 32-bit, type in bits 31–28: 0x0 CD_OFF, 0x1 CD_ON (time low 6 bits 27–22, x 21–11,
//!   y 10–0), 0x8 TIME_HIGH (bits 27–0 = time bits 33–6), 0xA EXT_TRIGGER, 0xE, 0xF (skipped).
//!
//! Events before the first TIME_HIGH have no time and are dropped (as Metavision's decoder does).
//!
//! Headers written by older Metavision software (e.g. a Gen3.1 VGA camera's: `% evt 2.0`,
//! `% plugin_name hal_plugin_gen31_fx3`, `% system_ID 28`) name the camera instead of the
//! geometry; the sensor size is then the one OpenEB gives that system id or plugin
//! ([`sensor_of`]), unless the header's integrator is not Prophesee.

use std::io::{BufRead, Write};
use std::path::Path;

use super::{EventIoError, EventSource, Format};
use crate::events::{EventError, EventStream};

/// Words decoded per chunk.
const CHUNK_WORDS: usize = 1 << 16;

/// Header facts.
#[derive(Debug, Clone, PartialEq)]
struct Header {
    version: Format,
    width: Option<u16>,
    height: Option<u16>,
    /// `% system_ID n` (decimal).
    system_id: Option<i64>,
    /// `% plugin_name …`.
    plugin: Option<String>,
    /// `% integrator_name …`.
    integrator: Option<String>,
}

/// The sensor (width, height) of a Prophesee camera from the header's system id, else its
/// plugin name, as OpenEB's table of systems gives them: the Gen3 / Gen3.1 VGA cameras
/// 640 × 480, the Gen4 / Gen4.1 HD cameras 1280 × 720. None for other integrators and for
/// unknown cameras.
fn sensor_of(h: &Header) -> Option<(u16, u16)> {
    if h.integrator.as_deref().is_some_and(|i| !i.eq_ignore_ascii_case("prophesee")) {
        return None;
    }
    const VGA: (u16, u16) = (640, 480);
    const HD: (u16, u16) = (1280, 720);
    let by_id = h.system_id.and_then(|id| match id {
        // CCAM3 Gen3, Gen3.1; CCAM4 Gen3 (rev A, rev B, their EVK proxies, the bridge); CCAM5
        // Gen3.1; VisionCam Gen3, Gen3.1 (and EVK proxies); EVK2 Gen3.1; EVK3 Gen3.1 (EVT3).
        0x15 | 0x1C | 0x17 | 0x97 | 0x19 | 0x99 | 0x1D | 0x23 | 0x21 | 0xA1 | 0x22 | 0xA2 | 0x29 | 0x28 => Some(VGA),
        // CCAM3 Gen4; CCAM5 Gen4 (and fixed frame); EVK2 Gen4, Gen4.1; EVK3 Gen4.1.
        0x1A | 0x1E | 0x2E | 0x1F | 0x27 | 0x30 => Some(HD),
        _ => None,
    });
    by_id.or_else(|| match h.plugin.as_deref()? {
        "hal_plugin_gen3_fx3" | "hal_plugin_gen31_fx3" | "hal_plugin_gen31_evk2" | "hal_plugin_gen31_evk3" => Some(VGA),
        "hal_plugin_gen4_fx3" | "hal_plugin_gen4_evk2" | "hal_plugin_gen41_evk2" | "hal_plugin_gen41_evk3" => Some(HD),
        _ => None,
    })
}

fn parse_header_line(line: &str, h: &mut Header) {
    let body = line.trim_start_matches('%').trim();
    let lower = body.to_ascii_lowercase();
    if lower.starts_with("evt ") {
        if lower.contains("2.0") {
            h.version = Format::Evt2;
        } else if lower.contains("3.0") {
            h.version = Format::Evt3;
        }
    } else if lower.starts_with("format") {
        let rest = lower.trim_start_matches("format").trim();
        if rest.starts_with("evt2") {
            h.version = Format::Evt2;
        } else if rest.starts_with("evt3") {
            h.version = Format::Evt3;
        }
        for kv in rest.split(';') {
            if let Some(v) = kv.strip_prefix("width=") {
                h.width = v.trim().parse().ok();
            } else if let Some(v) = kv.strip_prefix("height=") {
                h.height = v.trim().parse().ok();
            }
        }
    } else if let Some(v) = lower.strip_prefix("system_id") {
        h.system_id = v.trim().parse().ok();
    } else if lower.starts_with("plugin_name") {
        h.plugin = body.split_whitespace().nth(1).map(str::to_string);
    } else if lower.starts_with("integrator_name") {
        h.integrator = body.split_whitespace().nth(1).map(str::to_string);
    } else if let Some(g) = lower.strip_prefix("geometry") {
        if let Some((w, hh)) = g.trim().split_once('x') {
            h.width = w.trim().parse().ok();
            h.height = hh.trim().parse().ok();
        }
    }
}

/// Reads the `% ` header lines, leaving the reader at the first data byte.
fn read_header(r: &mut impl BufRead) -> Result<(Header, u64), EventIoError> {
    let mut h = Header { version: Format::Evt3, width: None, height: None, system_id: None, plugin: None, integrator: None };
    let mut consumed = 0u64;
    let mut saw_version = false;
    loop {
        let buf = r.fill_buf()?;
        if buf.len() < 2 || &buf[..2] != b"% " {
            break;
        }
        let mut line = Vec::new();
        let n = r.read_until(b'\n', &mut line)?;
        consumed += n as u64;
        let text = String::from_utf8_lossy(&line);
        let before = h.version;
        parse_header_line(&text, &mut h);
        let lower = text.to_ascii_lowercase();
        saw_version |= lower.contains("evt ") || lower.contains("format") || before != h.version;
        if text.trim_end() == "% end" {
            break;
        }
        if consumed > 1 << 20 {
            return Err(EventIoError::BadHeader { format: "EVT", what: "header longer than 1 MiB".into() });
        }
    }
    if !saw_version {
        return Err(EventIoError::BadHeader { format: "EVT", what: "no `% evt` or `% format` line".into() });
    }
    Ok((h, consumed))
}

/// The EVT version of a `.raw` file from its header.
pub fn detect_version(path: &Path) -> Result<Format, EventIoError> {
    let f = std::fs::File::open(path).map_err(|source| EventIoError::Io { path: path.to_path_buf(), source })?;
    let (h, _) = read_header(&mut std::io::BufReader::new(f))?;
    Ok(h.version)
}

/// Decoder state carried across chunks.
#[derive(Debug, Clone, Default)]
struct State {
    time_high: Option<i64>,
    time_low: i64,
    overflow: i64,
    y: u16,
    base_x: u16,
    polarity: bool,
    last_t: i64,
    index: usize,
}

/// Streaming EVT 2.0 / 3.0 reader.
pub struct EvtReader<R> {
    r: R,
    version: Format,
    width: u16,
    height: u16,
    state: State,
    bytes: Vec<u8>,
    pos: u64,
}

impl<R: BufRead> EvtReader<R> {
    /// Reads the header. `sensor_size` is used when the header gives no geometry; without
    /// either, the sensor the header's camera has ([`sensor_of`]).
    pub fn new(mut r: R, sensor_size: Option<(u16, u16)>) -> Result<Self, EventIoError> {
        let (h, consumed) = read_header(&mut r)?;
        let (width, height) = match (h.width, h.height, sensor_size, sensor_of(&h)) {
            (Some(w), Some(hh), _, _) if w > 0 && hh > 0 => (w, hh),
            (_, _, Some((w, hh)), _) if w > 0 && hh > 0 => (w, hh),
            (_, _, _, Some(size)) => size,
            _ => {
                return Err(EventIoError::BadHeader {
                    format: "EVT",
                    what: "no geometry in the header and no known camera (pass the sensor size)".into(),
                })
            }
        };
        Ok(Self { r, version: h.version, width, height, state: State::default(), bytes: vec![], pos: consumed })
    }

    /// EVT 3.0 or 2.0.
    pub fn version(&self) -> Format {
        self.version
    }

    fn emit(&mut self, out: &mut EventStream, t: i64, x: u16, y: u16, p: bool) -> Result<(), EventIoError> {
        let s = &mut self.state;
        if x >= self.width || y >= self.height {
            return Err(EventError::OutOfBounds { index: s.index, x: x as i64, y: y as i64, width: self.width, height: self.height }.into());
        }
        if t < s.last_t {
            return Err(EventError::NotSorted { index: s.index, t, previous: s.last_t }.into());
        }
        s.last_t = t;
        s.index += 1;
        out.push(t, x, y, p);
        Ok(())
    }

    fn decode_evt3(&mut self, words: &[u8], out: &mut EventStream) -> Result<(), EventIoError> {
        for w in words.chunks_exact(2) {
            let w = u16::from_le_bytes([w[0], w[1]]);
            let payload = w & 0x0fff;
            match w >> 12 {
                0x0 => self.state.y = payload & 0x07ff,
                0x2 => {
                    if let Some(th) = self.state.time_high {
                        let t = self.state.overflow + (th << 12) + self.state.time_low;
                        let y = self.state.y;
                        self.emit(out, t, payload & 0x07ff, y, payload & 0x0800 != 0)?;
                    }
                }
                0x3 => {
                    self.state.base_x = payload & 0x07ff;
                    self.state.polarity = payload & 0x0800 != 0;
                }
                k @ (0x4 | 0x5) => {
                    let (mask, n) = if k == 0x4 { (payload, 12u16) } else { (payload & 0xff, 8u16) };
                    if let Some(th) = self.state.time_high {
                        let t = self.state.overflow + (th << 12) + self.state.time_low;
                        let (y, p, bx) = (self.state.y, self.state.polarity, self.state.base_x);
                        for b in 0..n {
                            if mask & (1 << b) != 0 {
                                self.emit(out, t, bx + b, y, p)?;
                            }
                        }
                    }
                    self.state.base_x += n;
                }
                0x6 => self.state.time_low = payload as i64,
                0x8 => {
                    let th = payload as i64;
                    if let Some(prev) = self.state.time_high {
                        if th < prev {
                            self.state.overflow += 1 << 24;
                        }
                    }
                    self.state.time_high = Some(th);
                }
                _ => {} // triggers, others, continued
            }
        }
        Ok(())
    }

    fn decode_evt2(&mut self, words: &[u8], out: &mut EventStream) -> Result<(), EventIoError> {
        for w in words.chunks_exact(4) {
            let w = u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
            match w >> 28 {
                k @ (0x0 | 0x1) => {
                    if let Some(th) = self.state.time_high {
                        let t = (th << 6) + ((w >> 22) & 0x3f) as i64;
                        self.emit(out, t, ((w >> 11) & 0x7ff) as u16, (w & 0x7ff) as u16, k == 1)?;
                    }
                }
                0x8 => self.state.time_high = Some((w & 0x0fff_ffff) as i64),
                _ => {}
            }
        }
        Ok(())
    }
}

impl<R: BufRead> EventSource for EvtReader<R> {
    fn sensor_size(&self) -> (u16, u16) {
        (self.width, self.height)
    }

    fn next_chunk(&mut self) -> Result<Option<EventStream>, EventIoError> {
        let word = if self.version == Format::Evt2 { 4 } else { 2 };
        loop {
            self.bytes.resize(CHUNK_WORDS * word, 0);
            let mut n = 0;
            while n < self.bytes.len() {
                match self.r.read(&mut self.bytes[n..]) {
                    Ok(0) => break,
                    Ok(k) => n += k,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(e.into()),
                }
            }
            if n == 0 {
                return Ok(None);
            }
            if n % word != 0 {
                return Err(EventIoError::Truncated { format: "EVT", offset: self.pos + n as u64, what: format!("a {word}-byte word") });
            }
            self.pos += n as u64;
            let words = std::mem::take(&mut self.bytes);
            let mut out = EventStream::new(self.width, self.height);
            let r = if self.version == Format::Evt2 {
                self.decode_evt2(&words[..n], &mut out)
            } else {
                self.decode_evt3(&words[..n], &mut out)
            };
            self.bytes = words;
            r?;
            if !out.is_empty() {
                return Ok(Some(out));
            }
        }
    }
}

fn check_times(s: &EventStream) -> Result<(), EventIoError> {
    match s.t.iter().position(|&t| t < 0) {
        Some(i) => Err(EventIoError::Malformed {
            format: "EVT",
            offset: 0,
            what: format!("event {i}: negative time {} µs cannot be written", s.t[i]),
        }),
        None => Ok(()),
    }
}

/// Writes EVT 3.0 (header with geometry, then TIME_HIGH / TIME_LOW / ADDR_Y words only when they
/// change, and one ADDR_X per event). Times must be ≥ 0. As in every EVT 3.0 file the time is
/// kept modulo 2²⁴ µs and rebuilt from the rollovers, so a stream whose first event is at
/// t ≥ 2²⁴ µs (16.8 s) reads back shifted down by a multiple of 2²⁴ µs.
pub fn write_evt3(w: &mut impl Write, s: &EventStream) -> Result<(), EventIoError> {
    check_times(s)?;
    write!(w, "% evt 3.0\n% format EVT3;height={};width={}\n% geometry {}x{}\n% end\n", s.height, s.width, s.width, s.height)?;
    let (mut th, mut tl, mut y) = (None, None, None);
    let put = |v: u16, w: &mut dyn Write| w.write_all(&v.to_le_bytes());
    for i in 0..s.len() {
        let t = s.t[i];
        let (hi, lo) = (((t >> 12) & 0xfff) as u16, (t & 0xfff) as u16);
        if th != Some((t >> 12) as u64) {
            put(0x8000 | hi, w)?;
            th = Some((t >> 12) as u64);
        }
        if tl != Some(lo) {
            put(0x6000 | lo, w)?;
            tl = Some(lo);
        }
        if y != Some(s.y[i]) {
            put(s.y[i] & 0x7ff, w)?;
            y = Some(s.y[i]);
        }
        put(0x2000 | ((s.p[i] as u16) << 11) | (s.x[i] & 0x7ff), w)?;
    }
    Ok(())
}

/// Writes EVT 2.0. Times must be ≥ 0 and below 2³⁴ µs (the format's 34-bit time).
pub fn write_evt2(w: &mut impl Write, s: &EventStream) -> Result<(), EventIoError> {
    check_times(s)?;
    write!(w, "% evt 2.0\n% format EVT2;height={};width={}\n% end\n", s.height, s.width)?;
    let mut th = None;
    for i in 0..s.len() {
        let t = s.t[i] as u64;
        if th != Some(t >> 6) {
            w.write_all(&((0x8u32 << 28) | ((t >> 6) as u32 & 0x0fff_ffff)).to_le_bytes())?;
            th = Some(t >> 6);
        }
        let word = ((s.p[i] as u32) << 28) | (((t & 0x3f) as u32) << 22) | ((s.x[i] as u32 & 0x7ff) << 11) | (s.y[i] as u32 & 0x7ff);
        w.write_all(&word.to_le_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stream() -> EventStream {
        let mut s = EventStream::new(1280, 720);
        let mut g = hand_model::testing::XorShift::new(5);
        let mut t = 0i64;
        for _ in 0..50_000 {
            t += (g.uniform() * 1500.0) as i64; // ≈ 37 s in all: two 2²⁴ µs rollovers
            s.push(t, (g.uniform() * 1280.0) as u16, (g.uniform() * 720.0) as u16, g.uniform() < 0.5);
        }
        s
    }

    fn read(bytes: &[u8]) -> Result<EventStream, EventIoError> {
        let mut r = EvtReader::new(bytes, None)?;
        super::super::read_all(&mut r)
    }

    #[test]
    fn evt3_and_evt2_round_trip_across_time_rollovers() {
        let s = stream();
        assert!(*s.t.last().unwrap() > 2 * (1 << 24), "the test must cross the 24-bit rollover");
        for version in [Format::Evt3, Format::Evt2] {
            let mut buf = Vec::new();
            if version == Format::Evt3 { write_evt3(&mut buf, &s) } else { write_evt2(&mut buf, &s) }.unwrap();
            let mut r = EvtReader::new(&buf[..], None).unwrap();
            assert_eq!(r.version(), version);
            assert_eq!(super::super::read_all(&mut r).unwrap(), s, "{version:?}");
        }
    }

    /// Hand-written EVT3 words exercising the vectorised types.
    #[test]
    fn evt3_vector_words_give_one_event_per_mask_bit() {
        let mut b = b"% format EVT3;height=480;width=640\n% end\n".to_vec();
        for w in [0x8001u16, 0x6005, 0x0007, 0x3000 | 0x0800 | 100, 0x4000 | 0b1000_0000_0101, 0x5000 | 0b11, 0x2000 | 7] {
            b.extend_from_slice(&w.to_le_bytes());
        }
        let s = read(&b).unwrap();
        let t = (1 << 12) + 5;
        assert_eq!(s.t, vec![t; 6]);
        assert_eq!(s.x, vec![100, 102, 111, 112, 113, 7]);
        assert_eq!(s.y, vec![7; 6]);
        assert_eq!(s.p, vec![true, true, true, true, true, false]);
    }

    /// A header that names the camera but not the geometry (older Metavision software) gives
    /// that camera's sensor; an unknown camera or another integrator's keeps the error.
    #[test]
    fn the_sensor_size_comes_from_the_headers_camera_when_it_has_no_geometry() {
        let with = |header: &str| {
            let mut b = header.as_bytes().to_vec();
            // TIME_HIGH, then one CD_ON event at (600, 470): inside a VGA sensor.
            b.extend_from_slice(&(0x8000_0001u32).to_le_bytes());
            b.extend_from_slice(&(0x1000_0000u32 | (600 << 11) | 470).to_le_bytes());
            read(&b)
        };
        let gen31 = "% evt 2.0\n% integrator_name Prophesee\n% plugin_name hal_plugin_gen31_fx3\n% system_ID 28\n% end\n";
        let s = with(gen31).unwrap();
        assert_eq!((s.width, s.height, s.x[0], s.y[0]), (640, 480, 600, 470));
        let by_plugin = with("% evt 2.0\n% plugin_name hal_plugin_gen4_evk2\n% end\n").unwrap();
        assert_eq!((by_plugin.width, by_plugin.height), (1280, 720));
        for unknown in ["% evt 2.0\n% system_ID 3\n% end\n", "% evt 2.0\n% integrator_name Acme\n% system_ID 28\n% end\n"] {
            assert!(matches!(with(unknown), Err(EventIoError::BadHeader { .. })), "{unknown}");
        }
        // A geometry in the header wins over the camera's.
        let s = with("% evt 2.0\n% system_ID 28\n% geometry 1280x720\n% end\n").unwrap();
        assert_eq!((s.width, s.height), (1280, 720));
    }

    #[test]
    fn malformed_evt_inputs_give_typed_errors() {
        assert!(matches!(read(b"% date 2020\n% end\n"), Err(EventIoError::BadHeader { .. })));
        assert!(matches!(read(b"% evt 3.0\n% end\n\x01\x80"), Err(EventIoError::BadHeader { .. })), "no geometry");
        let mut b = b"% format EVT3;height=10;width=10\n% end\n".to_vec();
        for w in [0x8001u16, 0x0003, 0x2000 | 50] {
            b.extend_from_slice(&w.to_le_bytes());
        }
        assert!(matches!(read(&b), Err(EventIoError::Stream(EventError::OutOfBounds { x: 50, .. }))));
        b.truncate(b.len() - 1);
        assert!(matches!(read(&b), Err(EventIoError::Truncated { .. })));
        // Time going backwards without a TIME_HIGH wrap.
        let mut b = b"% format EVT3;height=10;width=10\n% end\n".to_vec();
        for w in [0x8001u16, 0x6009, 0x2001, 0x6002, 0x2001] {
            b.extend_from_slice(&w.to_le_bytes());
        }
        assert!(matches!(read(&b), Err(EventIoError::Stream(EventError::NotSorted { index: 1, .. }))));
    }
}
