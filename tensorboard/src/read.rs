//! Reading event files back: the records of a file, each CRC checked (for tests and tools; a
//! file a writer is still appending to may end in a partial record, which is left out).

use crate::masked_crc32c;

/// A record whose length or data does not match its CRC.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Corrupt {
    /// Byte offset of the record in the file.
    pub at: usize,
    pub what: &'static str,
}

impl std::fmt::Display for Corrupt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "event file record at byte {}: {} does not match its CRC", self.at, self.what)
    }
}

impl std::error::Error for Corrupt {}

/// The complete records of `file`, in order.
pub fn records(file: &[u8]) -> Result<Vec<&[u8]>, Corrupt> {
    let u32_at = |i: usize| u32::from_le_bytes(file[i..i + 4].try_into().expect("4 bytes"));
    let mut out = vec![];
    let mut at = 0;
    while at + 12 <= file.len() {
        let len_bytes = &file[at..at + 8];
        if u32_at(at + 8) != masked_crc32c(len_bytes) {
            return Err(Corrupt { at, what: "length" });
        }
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes")) as usize;
        let Some(end) = (at + 12).checked_add(len).filter(|e| e + 4 <= file.len()) else { break };
        let data = &file[at + 12..end];
        if u32_at(end) != masked_crc32c(data) {
            return Err(Corrupt { at, what: "data" });
        }
        out.push(data);
        at = end + 4;
    }
    Ok(out)
}
