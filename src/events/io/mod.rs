//! Event files: readers (AEDAT 4.0, Prophesee EVT 3.0 / 2.0 `.raw`, NumPy `.npz` / `.npy`, text)
//! detected by magic bytes and extension, and writers (`.npz`, text, AEDAT 4.0).
//!
//! Every reader is an [`EventSource`]: it hands out the recording chunk by chunk (an AEDAT4
//! packet, a block of EVT words, a block of text lines), so [`super::Windows`] reads a large
//! recording window by window. Everything a file says is checked; each problem is its own
//! [`EventIoError`] variant naming the offset or line.

pub mod aedat4;
pub mod evt;
pub mod npz;
pub mod text;

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use super::{EventError, EventStream};

/// Errors reading or writing event files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EventIoError {
    /// The OS refused (open, read, write).
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A read error inside a stream (no path known at that level).
    #[error("read error: {0}")]
    Read(#[from] std::io::Error),
    /// Neither the magic bytes nor the extension name a known format.
    #[error("{path}: unknown event file format (expected AEDAT4, EVT2/EVT3 .raw, .npz, .npy or text)")]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The file ends inside a structure.
    #[error("{format}: file truncated at byte {offset} (inside {what})")]
    Truncated {
        /// Format name.
        format: &'static str,
        /// Byte offset.
        offset: u64,
        /// What was being read.
        what: String,
    },
    /// A structure's content is invalid.
    #[error("{format}: malformed data at byte {offset}: {what}")]
    Malformed {
        /// Format name.
        format: &'static str,
        /// Byte offset (0 where unknown).
        offset: u64,
        /// What is wrong.
        what: String,
    },
    /// A compressed packet does not decompress.
    #[error("{format}: {codec} packet at byte {offset} does not decompress: {message}")]
    Decompress {
        /// Format name.
        format: &'static str,
        /// Codec name.
        codec: &'static str,
        /// Byte offset of the packet.
        offset: u64,
        /// The decoder's message.
        message: String,
    },
    /// A compression the reader does not know.
    #[error("AEDAT4: unsupported compression code {code}")]
    UnsupportedCompression {
        /// The header's code.
        code: i32,
    },
    /// An AEDAT4 file without an event stream.
    #[error("AEDAT4: no event stream (typeIdentifier EVTS) in the header")]
    NoEventStream,
    /// A header field is missing or unparsable.
    #[error("{format}: bad header: {what}")]
    BadHeader {
        /// Format name.
        format: &'static str,
        /// What is wrong.
        what: String,
    },
    /// NumPy container problems (zip, npy header).
    #[error("npz/npy: {0}")]
    Npy(String),
    /// A required array is absent.
    #[error("npz/npy: missing array `{name}` (need t, x, y, p)")]
    MissingArray {
        /// Array name.
        name: String,
    },
    /// An array of the wrong type or length.
    #[error("npz/npy: array `{name}`: {what}")]
    BadArray {
        /// Array name.
        name: String,
        /// What is wrong.
        what: String,
    },
    /// A text line that is not `t x y p`.
    #[error("text line {line}: {what}")]
    Text {
        /// Line number (1-based).
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// The decoded events break a stream invariant (order, sensor bounds).
    #[error(transparent)]
    Stream(#[from] EventError),
}

/// A source of events in time order, one chunk at a time.
pub trait EventSource {
    /// Sensor width and height (px).
    fn sensor_size(&self) -> (u16, u16);
    /// The next chunk (non-empty), or `None` at the end.
    fn next_chunk(&mut self) -> Result<Option<EventStream>, EventIoError>;
}

impl<S: EventSource + ?Sized> EventSource for Box<S> {
    fn sensor_size(&self) -> (u16, u16) {
        (**self).sensor_size()
    }
    fn next_chunk(&mut self) -> Result<Option<EventStream>, EventIoError> {
        (**self).next_chunk()
    }
}

/// An in-memory stream handed out in chunks of a fixed size (for formats read whole, and tests).
#[derive(Debug, Clone)]
pub struct ChunkedStream {
    stream: EventStream,
    chunk: usize,
    pos: usize,
}

impl ChunkedStream {
    /// Chunks of `chunk` events (at least 1).
    pub fn new(stream: EventStream, chunk: usize) -> Self {
        Self { stream, chunk: chunk.max(1), pos: 0 }
    }
}

impl EventSource for ChunkedStream {
    fn sensor_size(&self) -> (u16, u16) {
        (self.stream.width, self.stream.height)
    }
    fn next_chunk(&mut self) -> Result<Option<EventStream>, EventIoError> {
        if self.pos >= self.stream.len() {
            return Ok(None);
        }
        let end = (self.pos + self.chunk).min(self.stream.len());
        let out = self.stream.slice(self.pos..end).to_stream();
        self.pos = end;
        Ok(Some(out))
    }
}

/// File formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Format {
    /// iniVation AEDAT 4.0.
    Aedat4,
    /// Prophesee EVT 3.0 `.raw`.
    Evt3,
    /// Prophesee EVT 2.0 `.raw`.
    Evt2,
    /// NumPy archive with `t, x, y, p`.
    Npz,
    /// NumPy `.npy`: a structured array with fields `t, x, y, p`, or an N×4 array.
    Npy,
    /// Text lines `t x y p`.
    Text,
}

/// Reading options.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReadOptions {
    /// Units of text timestamps (default: detected, see [`text::TimeUnit`]).
    pub text_time: Option<text::TimeUnit>,
    /// Sensor size for formats that may not store it (text, npz without `width`/`height`,
    /// EVT without a geometry line). Default: the events' bounding box, or DAVIS346 for text.
    pub sensor_size: Option<(u16, u16)>,
    /// Sort events whose times go backwards (stably) instead of refusing them. Default: sort
    /// AEDAT4 (recorded DAVIS files have backward steps, and EvHandPose's loader sorts them),
    /// refuse in the formats that promise order (npz, npy, text). EVT is always strict: its
    /// time encoding reads a backward step as a malformed file.
    pub sort: Option<bool>,
}

impl ReadOptions {
    /// Whether a file of `format` is read sorted.
    pub fn sorts(&self, format: Format) -> bool {
        !matches!(format, Format::Evt2 | Format::Evt3) && self.sort.unwrap_or(format == Format::Aedat4)
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> EventIoError + '_ {
    move |source| EventIoError::Io { path: path.to_path_buf(), source }
}

/// The format of a file from its first bytes, then its extension.
pub fn detect(path: &Path) -> Result<Format, EventIoError> {
    let mut head = [0u8; 64];
    let mut f = File::open(path).map_err(io_err(path))?;
    let mut n = 0;
    while n < head.len() {
        match f.read(&mut head[n..]).map_err(io_err(path))? {
            0 => break,
            k => n += k,
        }
    }
    let head = &head[..n];
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    if head.starts_with(aedat4::MAGIC) {
        return Ok(Format::Aedat4);
    }
    if head.starts_with(b"PK\x03\x04") || head.starts_with(b"PK\x05\x06") {
        return Ok(Format::Npz);
    }
    if head.starts_with(b"\x93NUMPY") {
        return Ok(Format::Npy);
    }
    if head.starts_with(b"% ") || ext.as_deref() == Some("raw") {
        return evt::detect_version(path);
    }
    match ext.as_deref() {
        Some("aedat4") => Ok(Format::Aedat4),
        Some("npz") => Ok(Format::Npz),
        Some("npy") => Ok(Format::Npy),
        Some("txt" | "csv" | "dat") => Ok(Format::Text),
        _ if !head.is_empty() && head.iter().all(|b| b.is_ascii()) => Ok(Format::Text),
        _ => Err(EventIoError::UnknownFormat { path: path.to_path_buf() }),
    }
}

/// Opens any supported file as a streaming source. A file read sorted ([`ReadOptions::sorts`])
/// is read whole and sorted first, then handed out in chunks.
pub fn open(path: &Path, opts: &ReadOptions) -> Result<Box<dyn EventSource>, EventIoError> {
    let reader = || File::open(path).map(BufReader::new).map_err(io_err(path));
    let format = detect(path)?;
    if opts.sorts(format) {
        return Ok(Box::new(ChunkedStream::new(read_counted(path, opts)?.stream, 1 << 16)));
    }
    Ok(match format {
        Format::Aedat4 => Box::new(aedat4::Aedat4Reader::new(reader()?)?),
        Format::Evt3 | Format::Evt2 => Box::new(evt::EvtReader::new(reader()?, opts.sensor_size)?),
        Format::Npz => Box::new(ChunkedStream::new(npz::read_npz(path, opts.sensor_size)?, 1 << 16)),
        Format::Npy => Box::new(ChunkedStream::new(npz::read_npy(path, opts.sensor_size)?, 1 << 16)),
        Format::Text => Box::new(text::TextReader::new(reader()?, opts.text_time, opts.sensor_size)),
    })
}

/// Reads a whole file.
pub fn read(path: &Path, opts: &ReadOptions) -> Result<EventStream, EventIoError> {
    Ok(read_counted(path, opts)?.stream)
}

/// A whole file as read, with what sorting changed.
#[derive(Debug, Clone)]
pub struct ReadReport {
    /// The events, in time order.
    pub stream: EventStream,
    /// The number of backward time steps in the file's order (t_i < t_{i−1}), all sorted
    /// away; 0 where the format is read strictly.
    pub backward_steps: usize,
}

/// Reads a whole file; with [`ReadOptions::sorts`], events whose times go backwards are sorted
/// (stably: equal times keep the file's order) and counted instead of refused.
pub fn read_counted(path: &Path, opts: &ReadOptions) -> Result<ReadReport, EventIoError> {
    let reader = || File::open(path).map(BufReader::new).map_err(io_err(path));
    let format = detect(path)?;
    if !opts.sorts(format) {
        let mut src = open(path, opts)?;
        return Ok(ReadReport { stream: read_all(&mut src)?, backward_steps: 0 });
    }
    let (stream, backward_steps) = match format {
        Format::Npz => npz::read_npz_sorting(path, opts.sensor_size, true)?,
        Format::Npy => npz::read_npy_sorting(path, opts.sensor_size, true)?,
        f => {
            let mut src: Box<dyn EventSource> = match f {
                Format::Aedat4 => Box::new(aedat4::Aedat4Reader::new(reader()?)?.unordered()),
                _ => Box::new(text::TextReader::new(reader()?, opts.text_time, opts.sensor_size).unordered()),
            };
            let mut s = read_all(&mut src)?;
            let steps = s.sort_stable();
            s.validate()?;
            (s, steps)
        }
    };
    Ok(ReadReport { stream, backward_steps })
}

/// Drains a source into one stream.
pub fn read_all(src: &mut dyn EventSource) -> Result<EventStream, EventIoError> {
    let (w, h) = src.sensor_size();
    let mut out = EventStream::new(w, h);
    while let Some(c) = src.next_chunk()? {
        out.extend_from(&c);
    }
    Ok(out)
}

/// Writes a stream; the format follows the extension (`.npz`, `.aedat4` (LZ4), `.raw`
/// (Prophesee EVT 3.0; times must be ≥ 0), otherwise text in µs).
pub fn write(path: &Path, s: &EventStream) -> Result<(), EventIoError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let f = File::create(path).map_err(io_err(path))?;
    let mut w = std::io::BufWriter::new(f);
    match ext.as_deref() {
        Some("npz") => npz::write_npz(&mut w, s)?,
        Some("aedat4") => aedat4::write(&mut w, s, aedat4::Compression::Lz4)?,
        Some("raw") => evt::write_evt3(&mut w, s)?,
        _ => text::write(&mut w, s)?,
    }
    std::io::Write::flush(&mut w).map_err(io_err(path))?;
    Ok(())
}
