//! TensorBoard event files, written without TensorFlow or a protobuf crate: what
//! `tensorboard --logdir` reads is a sequence of CRC-framed records ([`record`]), each one
//! `Event` message of `tensorflow/core/util/event.proto` with a wall time, a step and either
//! the file version or a `Summary` of tagged values. Only the fields TensorBoard's scalar and
//! text dashboards read are encoded ([`proto`]).
//!
//! One writer per file; TensorBoard shows each directory holding event files as one run, so a
//! second writer of the same run (the evaluator beside the learner) takes a subdirectory.

mod crc32c;
pub mod proto;
pub mod read;
pub mod record;

pub use crc32c::{crc32c, masked_crc32c};

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// Seconds since the Unix epoch, as TensorBoard's wall_time.
pub fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// Appends events to one new `events.out.tfevents.<seconds>.<host>.<pid>` file in a directory.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates `dir` if needed and a new event file in it, which starts with the file version
    /// event TensorBoard expects first.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let wall = now();
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .ok()
            .filter(|h| !h.is_empty() && !h.contains('/'))
            .unwrap_or_else(|| "localhost".into());
        let path = dir.join(format!("events.out.tfevents.{}.{host}.{}", wall as u64, std::process::id()));
        let out = BufWriter::new(std::fs::OpenOptions::new().create_new(true).write(true).open(&path)?);
        let mut w = Self { path, out };
        w.write_event(&proto::file_version_event(wall))?;
        w.flush()?;
        Ok(w)
    }

    /// The file this writer appends to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// One event of scalars at `step` (non-finite values are left out: TensorBoard would draw a
    /// NaN as a gap anyway, and metrics.csv leaves such cells empty).
    pub fn scalars(&mut self, wall_time: f64, step: i64, values: &[(&str, f64)]) -> std::io::Result<()> {
        let finite: Vec<(&str, f32)> =
            values.iter().filter(|(_, v)| v.is_finite()).map(|&(t, v)| (t, v as f32)).collect();
        if finite.is_empty() {
            return Ok(());
        }
        self.write_event(&proto::scalars_event(wall_time, step, &finite))
    }

    /// One text value (TensorBoard's text dashboard renders it as Markdown).
    pub fn text(&mut self, wall_time: f64, step: i64, tag: &str, text: &str) -> std::io::Result<()> {
        self.write_event(&proto::text_event(wall_time, step, tag, text))
    }

    /// Makes what was written visible to a reader (TensorBoard polls the file).
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    fn write_event(&mut self, event: &[u8]) -> std::io::Result<()> {
        record::write(&mut self.out, event)
    }
}
