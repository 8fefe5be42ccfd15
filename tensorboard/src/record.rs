//! TFRecord framing: a little-endian u64 length, its masked CRC-32C, the data, the data's
//! masked CRC-32C.

use crate::masked_crc32c;
use std::io::Write;

/// Writes one record holding `data`.
pub fn write(out: &mut impl Write, data: &[u8]) -> std::io::Result<()> {
    let len = (data.len() as u64).to_le_bytes();
    out.write_all(&len)?;
    out.write_all(&masked_crc32c(&len).to_le_bytes())?;
    out.write_all(data)?;
    out.write_all(&masked_crc32c(data).to_le_bytes())
}
