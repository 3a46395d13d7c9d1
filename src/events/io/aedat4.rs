//! AEDAT 4.0 (iniVation DV; DAVIS346 recordings, EvRealHands).
//!
//! Layout: magic `#!AER-DAT4.0\r\n`; i32 header length; the IOHeader flatbuffer (identifier
//! `IOHE`: field 0 compression i32 — 0 none, 1 LZ4, 2 LZ4 high, 3 ZSTD, 4 ZSTD high —, field 1
//! data-table position i64 (−1: none), field 2 the XML info node naming the streams). Then
//! packets until the data table (or the end): i32 stream id, i32 size, `size` bytes of a
//! size-prefixed flatbuffer, compressed whole as an LZ4 or ZSTD frame. An event packet (`EVTS`)
//! holds field 0, a vector of 16-byte structs: i64 t (µs), i16 x, i16 y, u8 polarity, 3 bytes
//! padding. Other streams (frames, IMU, triggers) are skipped. The flatbuffers are read with
//! bounds-checked offsets of our own (two tables, no generated code).

use std::io::{Read, Write};

use super::{EventIoError, EventSource};
use crate::events::{EventError, EventStream};

/// The file's first bytes.
pub const MAGIC: &[u8] = b"#!AER-DAT4.0\r\n";
const FORMAT: &str = "AEDAT4";
/// Largest header or packet accepted (bytes) and largest decompressed packet: bounds what a
/// corrupt length field can make us allocate.
const MAX_BLOCK: usize = 1 << 28;

/// Packet compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// None.
    None,
    /// LZ4 frame (also LZ4 high).
    Lz4,
    /// ZSTD frame (also ZSTD high).
    Zstd,
}

impl Compression {
    fn from_code(code: i32) -> Result<Self, EventIoError> {
        match code {
            0 => Ok(Self::None),
            1 | 2 => Ok(Self::Lz4),
            3 | 4 => Ok(Self::Zstd),
            code => Err(EventIoError::UnsupportedCompression { code }),
        }
    }

    fn code(self) -> i32 {
        match self {
            Self::None => 0,
            Self::Lz4 => 1,
            Self::Zstd => 3,
        }
    }
}

/// A bounds-checked view of one flatbuffer (offsets relative to its start).
struct Flat<'a> {
    buf: &'a [u8],
    /// File offset of `buf[0]`, for error messages.
    at: u64,
}

impl<'a> Flat<'a> {
    fn bad(&self, what: impl Into<String>) -> EventIoError {
        EventIoError::Malformed { format: FORMAT, offset: self.at, what: what.into() }
    }

    fn bytes(&self, off: usize, n: usize) -> Result<&'a [u8], EventIoError> {
        off.checked_add(n)
            .and_then(|end| self.buf.get(off..end))
            .ok_or_else(|| self.bad(format!("offset {off}+{n} beyond the {}-byte flatbuffer", self.buf.len())))
    }

    fn u16(&self, off: usize) -> Result<u16, EventIoError> {
        Ok(u16::from_le_bytes(self.bytes(off, 2)?.try_into().unwrap_or_default()))
    }

    fn u32(&self, off: usize) -> Result<u32, EventIoError> {
        Ok(u32::from_le_bytes(self.bytes(off, 4)?.try_into().unwrap_or_default()))
    }

    fn i32(&self, off: usize) -> Result<i32, EventIoError> {
        Ok(i32::from_le_bytes(self.bytes(off, 4)?.try_into().unwrap_or_default()))
    }

    fn i64(&self, off: usize) -> Result<i64, EventIoError> {
        Ok(i64::from_le_bytes(self.bytes(off, 8)?.try_into().unwrap_or_default()))
    }

    /// The root table's position after checking the file identifier.
    fn root(&self, identifier: &[u8; 4]) -> Result<usize, EventIoError> {
        let root = self.u32(0)? as usize;
        let id = self.bytes(4, 4)?;
        if id != identifier {
            return Err(self.bad(format!(
                "file identifier {:?}, expected {:?}",
                String::from_utf8_lossy(id),
                String::from_utf8_lossy(identifier)
            )));
        }
        Ok(root)
    }

    /// Position of field `index` of the table at `table`, or None when absent (default value).
    fn field(&self, table: usize, index: usize) -> Result<Option<usize>, EventIoError> {
        let vt = table as i64 - self.i32(table)? as i64;
        if vt < 0 {
            return Err(self.bad("vtable before the buffer"));
        }
        let vt = vt as usize;
        let vt_len = self.u16(vt)? as usize;
        let slot = 4 + 2 * index;
        if slot + 2 > vt_len {
            return Ok(None);
        }
        match self.u16(vt + slot)? as usize {
            0 => Ok(None),
            off => Ok(Some(table + off)),
        }
    }

    /// Follows a uoffset field to a vector: (position of the first element, length).
    fn vector(&self, field_pos: usize) -> Result<(usize, usize), EventIoError> {
        let v = field_pos + self.u32(field_pos)? as usize;
        Ok((v + 4, self.u32(v)? as usize))
    }
}

/// The event stream named by the header's XML: (stream id, width, height).
fn event_stream_of(xml: &str) -> Result<(i32, u16, u16), EventIoError> {
    let doc =
        roxmltree::Document::parse(xml).map_err(|e| EventIoError::BadHeader { format: FORMAT, what: format!("info node XML: {e}") })?;
    let attr = |n: roxmltree::Node, key: &str| {
        n.children()
            .find(|c| c.has_tag_name("attr") && c.attribute("key") == Some(key))
            .and_then(|c| c.text())
            .map(str::trim)
            .map(str::to_owned)
    };
    for out in doc.descendants().filter(|n| n.has_tag_name("node") && n.attribute("name") == Some("outInfo")) {
        for stream in out.children().filter(|n| n.has_tag_name("node")) {
            if attr(stream, "typeIdentifier").as_deref() != Some("EVTS") {
                continue;
            }
            let id = stream.attribute("name").and_then(|s| s.parse::<i32>().ok());
            let info = stream.children().find(|n| n.has_tag_name("node") && n.attribute("name") == Some("info"));
            let size = |k: &str| info.and_then(|i| attr(i, k)).and_then(|s| s.parse::<u16>().ok()).filter(|&v| v > 0);
            return match (id, size("sizeX"), size("sizeY")) {
                (Some(id), Some(w), Some(h)) => Ok((id, w, h)),
                _ => Err(EventIoError::BadHeader { format: FORMAT, what: "event stream without a numeric id, sizeX and sizeY".into() }),
            };
        }
    }
    Err(EventIoError::NoEventStream)
}

/// Reads exactly `buf.len()` bytes; Ok(false) on a clean end before the first byte.
fn read_block(r: &mut impl Read, buf: &mut [u8], offset: u64, what: &str) -> Result<bool, EventIoError> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) if n == 0 => return Ok(false),
            Ok(0) => return Err(EventIoError::Truncated { format: FORMAT, offset: offset + n as u64, what: what.into() }),
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(true)
}

/// Decodes one LZ4 frame (the LZ4F format DV writes: header, blocks, end mark, optional
/// checksums — which are skipped, not verified) into `out`, block by block straight into the
/// output (linked blocks use the output so far as their dictionary). lz4_flex's `FrameDecoder`
/// allocates its block buffers per frame and copies through `Read`; one frame per packet made
/// that the bottleneck (32 vs 45+ M events/s).
fn lz4_frame_decode(input: &[u8], out: &mut Vec<u8>) -> Result<(), String> {
    let take = |pos: &mut usize, n: usize| -> Result<&[u8], String> {
        let s = input.get(*pos..*pos + n).ok_or_else(|| format!("frame ends at byte {} inside a {n}-byte field", input.len()))?;
        *pos += n;
        Ok(s)
    };
    let mut pos = 0;
    let magic = u32::from_le_bytes(take(&mut pos, 4)?.try_into().unwrap_or_default());
    if magic != 0x184D_2204 {
        return Err(format!("frame magic {magic:#x}, expected 0x184d2204"));
    }
    let (flg, bd) = (take(&mut pos, 1)?[0], take(&mut pos, 1)?[0]);
    if flg >> 6 != 1 {
        return Err(format!("frame version {}", flg >> 6));
    }
    let independent = flg & 0x20 != 0;
    let block_checksum = flg & 0x10 != 0;
    let content_size = flg & 0x08 != 0;
    let content_checksum = flg & 0x04 != 0;
    let max_block = match (bd >> 4) & 7 {
        4 => 64 << 10,
        5 => 256 << 10,
        6 => 1 << 20,
        7 => 4 << 20,
        b => return Err(format!("block size code {b}")),
    };
    if content_size {
        take(&mut pos, 8)?;
    }
    if flg & 0x01 != 0 {
        return Err("frames with a dictionary id are not supported".into());
    }
    take(&mut pos, 1)?; // header checksum
    loop {
        let size = u32::from_le_bytes(take(&mut pos, 4)?.try_into().unwrap_or_default());
        if size == 0 {
            break;
        }
        let (raw, len) = (size & 0x8000_0000 != 0, (size & 0x7fff_ffff) as usize);
        if len > max_block {
            return Err(format!("block of {len} bytes exceeds the frame's {max_block}"));
        }
        let block = take(&mut pos, len)?;
        let start = out.len();
        if start + max_block > MAX_BLOCK {
            return Err(format!("inflates beyond {MAX_BLOCK} bytes"));
        }
        if raw {
            out.extend_from_slice(block);
        } else {
            out.resize(start + max_block, 0);
            let (head, tail) = out.split_at_mut(start);
            let n = if independent {
                lz4_flex::block::decompress_into(block, tail)
            } else {
                lz4_flex::block::decompress_into_with_dict(block, tail, &head[head.len().saturating_sub(64 << 10)..])
            }
            .map_err(|e| e.to_string())?;
            out.truncate(start + n);
        }
        if block_checksum {
            take(&mut pos, 4)?;
        }
    }
    if content_checksum {
        take(&mut pos, 4)?;
    }
    Ok(())
}

/// Streaming AEDAT4 reader: up to 16 event packets per chunk.
pub struct Aedat4Reader<R> {
    r: R,
    pos: u64,
    compression: Compression,
    data_table: Option<u64>,
    stream_id: i32,
    width: u16,
    height: u16,
    last_t: Option<i64>,
    n_read: usize,
    scratch: Scratch,
    check_order: bool,
}

impl<R: Read> Aedat4Reader<R> {
    /// Reads and checks the header.
    pub fn new(mut r: R) -> Result<Self, EventIoError> {
        let mut magic = [0u8; 14];
        if !read_block(&mut r, &mut magic, 0, "magic")? || magic != MAGIC {
            return Err(EventIoError::BadHeader { format: FORMAT, what: format!("magic {:?}", String::from_utf8_lossy(&magic)) });
        }
        let mut len = [0u8; 4];
        if !read_block(&mut r, &mut len, 14, "header length")? {
            return Err(EventIoError::Truncated { format: FORMAT, offset: 14, what: "header length".into() });
        }
        let len = i32::from_le_bytes(len);
        if len < 8 || len as usize > MAX_BLOCK {
            return Err(EventIoError::BadHeader { format: FORMAT, what: format!("header length {len}") });
        }
        let mut hdr = vec![0u8; len as usize];
        if !read_block(&mut r, &mut hdr, 18, "IOHeader")? {
            return Err(EventIoError::Truncated { format: FORMAT, offset: 18, what: "IOHeader".into() });
        }
        let fb = Flat { buf: &hdr, at: 18 };
        let root = fb.root(b"IOHE")?;
        let compression = match fb.field(root, 0)? {
            Some(p) => Compression::from_code(fb.i32(p)?)?,
            None => Compression::None,
        };
        let data_table = match fb.field(root, 1)? {
            Some(p) => Some(fb.i64(p)?).filter(|&v| v >= 0).map(|v| v as u64),
            None => None,
        };
        let Some(info) = fb.field(root, 2)? else {
            return Err(EventIoError::BadHeader { format: FORMAT, what: "no info node".into() });
        };
        let (s, n) = fb.vector(info)?;
        let xml = std::str::from_utf8(fb.bytes(s, n)?)
            .map_err(|e| EventIoError::BadHeader { format: FORMAT, what: format!("info node is not UTF-8: {e}") })?;
        let (stream_id, width, height) = event_stream_of(xml)?;
        Ok(Self {
            r,
            pos: 18 + len as u64,
            compression,
            data_table,
            stream_id,
            width,
            height,
            last_t: None,
            n_read: 0,
            scratch: Scratch::default(),
            check_order: true,
        })
    }

    /// Hands out the events in file order without refusing a timestamp that goes backwards
    /// (recorded DAVIS files have such steps); the caller sorts ([`super::read_counted`]).
    pub fn unordered(mut self) -> Self {
        self.check_order = false;
        self
    }

    /// The packet compression the header names.
    pub fn compression(&self) -> Compression {
        self.compression
    }

    /// The next raw packet of the event stream (others skipped), or None at the end.
    fn read_packet(&mut self) -> Result<Option<(u64, Vec<u8>)>, EventIoError> {
        loop {
            if self.data_table.is_some_and(|d| self.pos >= d) {
                return Ok(None);
            }
            let at = self.pos;
            let mut head = [0u8; 8];
            if !read_block(&mut self.r, &mut head, at, "packet header")? {
                return Ok(None);
            }
            let id = i32::from_le_bytes([head[0], head[1], head[2], head[3]]);
            let size = i32::from_le_bytes([head[4], head[5], head[6], head[7]]);
            if size < 0 || size as usize > MAX_BLOCK {
                return Err(EventIoError::Malformed { format: FORMAT, offset: at, what: format!("packet size {size}") });
            }
            let mut packet = vec![0u8; size as usize];
            if !read_block(&mut self.r, &mut packet, at + 8, "packet")? && size > 0 {
                return Err(EventIoError::Truncated { format: FORMAT, offset: at + 8, what: "packet".into() });
            }
            self.pos = at + 8 + size as u64;
            if id == self.stream_id {
                return Ok(Some((at, packet)));
            }
        }
    }
}

/// Per-thread decoding state: the inflate buffer and a ZSTD context.
#[derive(Default)]
struct Scratch {
    inflated: Vec<u8>,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
}

/// Decompresses one packet into `s.inflated`.
fn inflate(compression: Compression, packet: &[u8], at: u64, s: &mut Scratch) -> Result<(), EventIoError> {
    let err = |codec: &'static str| {
        move |e: std::io::Error| EventIoError::Decompress { format: FORMAT, codec, offset: at, message: e.to_string() }
    };
    s.inflated.clear();
    match compression {
        Compression::None => s.inflated.extend_from_slice(packet),
        Compression::Lz4 => lz4_frame_decode(packet, &mut s.inflated).map_err(|message| EventIoError::Decompress {
            format: FORMAT,
            codec: "LZ4",
            offset: at,
            message,
        })?,
        Compression::Zstd => {
            // One decompression context per thread (creating one per packet cost more than the
            // decompression); frames that state their size decode in one call, others through
            // the streaming decoder.
            match zstd::zstd_safe::get_frame_content_size(packet).ok().flatten() {
                Some(n) if n as usize <= MAX_BLOCK => {
                    let d = match &mut s.zstd {
                        Some(d) => d,
                        None => s.zstd.insert(zstd::bulk::Decompressor::new().map_err(err("ZSTD"))?),
                    };
                    s.inflated.reserve(n as usize);
                    d.decompress_to_buffer(packet, &mut s.inflated).map_err(err("ZSTD"))?;
                }
                _ => {
                    let mut d = zstd::stream::read::Decoder::with_buffer(packet).map_err(err("ZSTD"))?;
                    (&mut d).take(MAX_BLOCK as u64 + 1).read_to_end(&mut s.inflated).map_err(err("ZSTD"))?;
                }
            }
        }
    }
    if s.inflated.len() > MAX_BLOCK {
        return Err(EventIoError::Malformed { format: FORMAT, offset: at, what: format!("packet inflates beyond {MAX_BLOCK} bytes") });
    }
    Ok(())
}

/// Decodes an inflated event packet; order and bounds are checked within the packet, with
/// error indices relative to its first event.
fn decode_events(buf: &[u8], at: u64, width: u16, height: u16, check_order: bool) -> Result<EventStream, EventIoError> {
    let outer = Flat { buf, at };
    let size = outer.u32(0)? as usize;
    if size + 4 > buf.len() {
        return Err(outer.bad(format!("size prefix {size} exceeds the {}-byte packet", buf.len())));
    }
    let fb = Flat { buf: &buf[4..4 + size], at };
    let root = fb.root(b"EVTS")?;
    let mut out = EventStream::new(width, height);
    let Some(f) = fb.field(root, 0)? else { return Ok(out) };
    let (start, n) = fb.vector(f)?;
    let data = fb.bytes(start, n.checked_mul(16).ok_or_else(|| fb.bad("event count overflows"))?)?;
    // One pass per column (each vectorises; a packet is ≤ 80 KB, so the passes stay in cache),
    // then the checks.
    let field = |e: &[u8], a: usize| i16::from_le_bytes([e[a], e[a + 1]]);
    out.t = data.chunks_exact(16).map(|e| i64::from_le_bytes([e[0], e[1], e[2], e[3], e[4], e[5], e[6], e[7]])).collect();
    let xs: Vec<i16> = data.chunks_exact(16).map(|e| field(e, 8)).collect();
    let ys: Vec<i16> = data.chunks_exact(16).map(|e| field(e, 10)).collect();
    out.p = data.chunks_exact(16).map(|e| e[12] != 0).collect();
    let mut last = i64::MIN;
    let mut ok = true;
    for (&t, (&x, &y)) in out.t.iter().zip(xs.iter().zip(&ys)) {
        ok &= (t >= last || !check_order) & (x >= 0) & (y >= 0) & ((x as u16) < width) & ((y as u16) < height);
        last = t;
    }
    if !ok {
        let mut last = i64::MIN;
        for k in 0..n {
            let (t, x, y) = (out.t[k], xs[k], ys[k]);
            if t < last && check_order {
                return Err(EventError::NotSorted { index: k, t, previous: last }.into());
            }
            if x < 0 || y < 0 || x as u16 >= width || y as u16 >= height {
                return Err(EventError::OutOfBounds { index: k, x: x as i64, y: y as i64, width, height }.into());
            }
            last = t;
        }
    }
    out.x = xs.into_iter().map(|v| v as u16).collect();
    out.y = ys.into_iter().map(|v| v as u16).collect();
    Ok(out)
}

/// Shifts the event index of a within-packet error by the events before the packet.
fn offset_index(e: EventIoError, offset: usize) -> EventIoError {
    match e {
        EventIoError::Stream(EventError::NotSorted { index, t, previous }) => {
            EventError::NotSorted { index: index + offset, t, previous }.into()
        }
        EventIoError::Stream(EventError::OutOfBounds { index, x, y, width, height }) => {
            EventError::OutOfBounds { index: index + offset, x, y, width, height }.into()
        }
        e => e,
    }
}

/// Packets decompressed together per chunk (in parallel when there are several).
const BATCH: usize = 16;

impl<R: Read> EventSource for Aedat4Reader<R> {
    fn sensor_size(&self) -> (u16, u16) {
        (self.width, self.height)
    }

    /// Up to `BATCH` (16) event packets, decompressed and decoded in parallel (rayon; the output
    /// does not depend on the thread count), checked in order, as one chunk.
    fn next_chunk(&mut self) -> Result<Option<EventStream>, EventIoError> {
        use rayon::prelude::*;
        loop {
            let mut packets = Vec::with_capacity(BATCH);
            while packets.len() < BATCH {
                match self.read_packet()? {
                    Some(p) => packets.push(p),
                    None => break,
                }
            }
            if packets.is_empty() {
                return Ok(None);
            }
            let (c, w, h, check) = (self.compression, self.width, self.height, self.check_order);
            let decode = |s: &mut Scratch, (at, bytes): &(u64, Vec<u8>)| {
                inflate(c, bytes, *at, s).and_then(|()| decode_events(&s.inflated, *at, w, h, check))
            };
            let decoded: Vec<Result<EventStream, EventIoError>> = if packets.len() > 1 {
                packets.par_iter().map_init(Scratch::default, decode).collect()
            } else {
                packets.iter().map(|p| decode(&mut self.scratch, p)).collect()
            };
            let mut out = EventStream::new(w, h);
            for d in decoded {
                let chunk = d.map_err(|e| offset_index(e, self.n_read))?;
                if let (Some(&first), Some(last), true) = (chunk.t.first(), self.last_t, self.check_order) {
                    if first < last {
                        return Err(EventError::NotSorted { index: self.n_read, t: first, previous: last }.into());
                    }
                }
                self.n_read += chunk.len();
                self.last_t = chunk.t.last().copied().or(self.last_t);
                out.extend_from(&chunk);
            }
            if !out.is_empty() {
                return Ok(Some(out));
            }
        }
    }
}

/// Writes an AEDAT4 file with one DAVIS-style event stream (id 0), packets of ≤ 5000 events
/// (as DV writes them), no data table (position −1, which readers treat as "scan the packets").
pub fn write(w: &mut impl Write, s: &EventStream, compression: Compression) -> Result<(), EventIoError> {
    let xml = format!(
        "<dv version=\"2.0\">\n    <node name=\"outInfo\" path=\"/outInfo/\">\n        <node name=\"0\" path=\"/outInfo/0/\">\n            \
         <attr key=\"compression\" type=\"string\">{}</attr>\n            <attr key=\"originalModuleName\" type=\"string\">evhandfit</attr>\n            \
         <attr key=\"originalOutputName\" type=\"string\">events</attr>\n            <attr key=\"typeDescription\" type=\"string\">Array of events (polarity ON/OFF).</attr>\n            \
         <attr key=\"typeIdentifier\" type=\"string\">EVTS</attr>\n            <node name=\"info\" path=\"/outInfo/0/info/\">\n                \
         <attr key=\"sizeX\" type=\"int\">{}</attr>\n                <attr key=\"sizeY\" type=\"int\">{}</attr>\n                \
         <attr key=\"source\" type=\"string\">evhandfit</attr>\n            </node>\n        </node>\n    </node>\n</dv>\n",
        match compression {
            Compression::None => "NONE",
            Compression::Lz4 => "LZ4",
            Compression::Zstd => "ZSTD",
        },
        s.width,
        s.height
    );
    // IOHeader: root → table at 24; vtable at 8 [10, 20, comp +4, dtp +8, info +16].
    let mut h = Vec::new();
    h.extend_from_slice(&24u32.to_le_bytes());
    h.extend_from_slice(b"IOHE");
    for v in [10u16, 20, 4, 8, 16] {
        h.extend_from_slice(&v.to_le_bytes());
    }
    h.resize(24, 0);
    h.extend_from_slice(&16i32.to_le_bytes());
    h.extend_from_slice(&compression.code().to_le_bytes());
    h.extend_from_slice(&(-1i64).to_le_bytes());
    h.extend_from_slice(&(44u32 - 40).to_le_bytes());
    h.resize(44, 0);
    h.extend_from_slice(&(xml.len() as u32).to_le_bytes());
    h.extend_from_slice(xml.as_bytes());
    h.push(0);
    h.resize(h.len().div_ceil(8) * 8, 0);
    w.write_all(MAGIC)?;
    w.write_all(&(h.len() as i32).to_le_bytes())?;
    w.write_all(&h)?;
    for start in (0..s.len()).step_by(5000) {
        let end = (start + 5000).min(s.len());
        // EventPacket, size-prefixed: [size][root 16]["EVTS"][vtable 6, 8, +4][pad][table: soff 8,
        // uoffset → vector at 28][pad][len][events].
        let n = end - start;
        let mut b = Vec::with_capacity(36 + 16 * n);
        b.extend_from_slice(&((32 + 16 * n) as u32).to_le_bytes());
        b.extend_from_slice(&16u32.to_le_bytes());
        b.extend_from_slice(b"EVTS");
        for v in [6u16, 8, 4] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.resize(4 + 16, 0);
        b.extend_from_slice(&8i32.to_le_bytes());
        b.extend_from_slice(&(28u32 - 20).to_le_bytes());
        b.resize(4 + 28, 0);
        b.extend_from_slice(&(n as u32).to_le_bytes());
        for i in start..end {
            b.extend_from_slice(&s.t[i].to_le_bytes());
            b.extend_from_slice(&(s.x[i] as i16).to_le_bytes());
            b.extend_from_slice(&(s.y[i] as i16).to_le_bytes());
            b.extend_from_slice(&[s.p[i] as u8, 0, 0, 0]);
        }
        let payload = match compression {
            Compression::None => b,
            Compression::Lz4 => {
                let mut e = lz4_flex::frame::FrameEncoder::new(Vec::new());
                e.write_all(&b)?;
                e.finish().map_err(|e| EventIoError::Read(std::io::Error::other(e)))?
            }
            Compression::Zstd => zstd::bulk::compress(&b, 1)?,
        };
        w.write_all(&0i32.to_le_bytes())?;
        w.write_all(&(payload.len() as i32).to_le_bytes())?;
        w.write_all(&payload)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_stream(n: usize) -> EventStream {
        let mut s = EventStream::new(346, 260);
        let mut g = hand_model::testing::XorShift::new(11);
        let mut t = 1_700_000_000_000_000i64;
        for _ in 0..n {
            t += (g.uniform() * 300.0) as i64;
            s.push(t, (g.uniform() * 346.0) as u16, (g.uniform() * 260.0) as u16, g.uniform() < 0.5);
        }
        s
    }

    #[test]
    fn written_files_read_back_exactly_for_every_compression() {
        let s = random_stream(12_345);
        for c in [Compression::None, Compression::Lz4, Compression::Zstd] {
            let mut buf = Vec::new();
            write(&mut buf, &s, c).unwrap();
            let mut r = Aedat4Reader::new(&buf[..]).unwrap();
            assert_eq!(r.compression(), c);
            let back = super::super::read_all(&mut r).unwrap();
            assert_eq!(back, s, "{c:?}");
        }
    }

    #[test]
    fn every_truncation_of_a_file_is_a_typed_error_or_a_prefix() {
        let s = random_stream(700);
        for c in [Compression::None, Compression::Lz4] {
            let mut buf = Vec::new();
            write(&mut buf, &s, c).unwrap();
            for cut in (0..buf.len()).step_by(37) {
                let res = Aedat4Reader::new(&buf[..cut]).and_then(|mut r| super::super::read_all(&mut r));
                match res {
                    Ok(back) => assert!(back.len() <= s.len() && back.t[..] == s.t[..back.len()]),
                    Err(e) => assert!(
                        matches!(
                            e,
                            EventIoError::Truncated { .. }
                                | EventIoError::BadHeader { .. }
                                | EventIoError::Decompress { .. }
                                | EventIoError::Malformed { .. }
                        ),
                        "cut {cut}: {e:?}"
                    ),
                }
            }
        }
    }

    #[test]
    fn corrupt_fields_name_the_problem() {
        let s = random_stream(100);
        let mut buf = Vec::new();
        write(&mut buf, &s, Compression::None).unwrap();
        let hlen = i32::from_le_bytes(buf[14..18].try_into().unwrap()) as usize;
        // Bad magic.
        let mut b = buf.clone();
        b[3] = b'X';
        assert!(matches!(Aedat4Reader::new(&b[..]), Err(EventIoError::BadHeader { .. })));
        // Wrong header identifier.
        let mut b = buf.clone();
        b[18 + 4] = b'X';
        assert!(matches!(Aedat4Reader::new(&b[..]), Err(EventIoError::Malformed { .. })));
        // Unknown compression code.
        let mut b = buf.clone();
        b[18 + 28..18 + 32].copy_from_slice(&9i32.to_le_bytes());
        assert!(matches!(Aedat4Reader::new(&b[..]), Err(EventIoError::UnsupportedCompression { code: 9 })));
        // Negative packet size.
        let mut b = buf.clone();
        let p = 18 + hlen;
        b[p + 4..p + 8].copy_from_slice(&(-5i32).to_le_bytes());
        let e = Aedat4Reader::new(&b[..]).and_then(|mut r| super::super::read_all(&mut r)).unwrap_err();
        assert!(matches!(e, EventIoError::Malformed { .. }), "{e:?}");
        // An x outside the sensor.
        let mut b = buf.clone();
        let first_event = p + 8 + 4 + 32;
        b[first_event + 8..first_event + 10].copy_from_slice(&400i16.to_le_bytes());
        let e = Aedat4Reader::new(&b[..]).and_then(|mut r| super::super::read_all(&mut r)).unwrap_err();
        assert!(matches!(e, EventIoError::Stream(EventError::OutOfBounds { index: 0, x: 400, .. })), "{e:?}");
        // Garbage LZ4.
        let mut buf = Vec::new();
        write(&mut buf, &s, Compression::Lz4).unwrap();
        let p = 18 + i32::from_le_bytes(buf[14..18].try_into().unwrap()) as usize;
        buf[p + 8..p + 12].copy_from_slice(b"junk");
        let e = Aedat4Reader::new(&buf[..]).and_then(|mut r| super::super::read_all(&mut r)).unwrap_err();
        assert!(matches!(e, EventIoError::Decompress { codec: "LZ4", .. }), "{e:?}");
    }

    #[test]
    fn header_xml_without_an_event_stream_is_an_error() {
        let xml = "<dv><node name=\"outInfo\" path=\"/outInfo/\"><node name=\"0\" path=\"/outInfo/0/\"><attr key=\"typeIdentifier\" type=\"string\">FRME</attr></node></node></dv>";
        assert!(matches!(event_stream_of(xml), Err(EventIoError::NoEventStream)));
        assert!(matches!(event_stream_of("<dv"), Err(EventIoError::BadHeader { .. })));
    }
}
