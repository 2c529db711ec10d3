//! MCAP records walked one at a time, every length field inside a record checked against the
//! record before the `mcap` crate parses it.
//!
//! The crate reserves a string's or a map's claimed length before reading it, so one damaged
//! length field asked for up to 4 GiB at once, which aborts the process where memory is
//! limited (`ulimit -v`). Here such a record is damage, reported with its offset, and never
//! reaches the parser. Layouts are those of the MCAP specification, record by record.

/// The records in `buf` from `at` on, each a 1-byte opcode, an 8-byte little-endian length
/// and its body; offsets in messages are counted from `base`. Ends after a footer, at the end
/// of `buf`, or at the first record that is cut short or whose fields overrun it (an error).
pub(crate) struct Records<'a> {
    buf: &'a [u8],
    at: usize,
    base: usize,
}

impl<'a> Records<'a> {
    /// The records of a whole file, after its leading magic.
    pub fn of_file(buf: &'a [u8]) -> Result<Self, String> {
        if !buf.starts_with(mcap::MAGIC) {
            return Err(if mcap::MAGIC.starts_with(buf) {
                "the file ends inside its magic bytes: it was cut short".into()
            } else {
                "the file does not begin with MCAP's magic bytes".into()
            });
        }
        Ok(Self {
            buf,
            at: mcap::MAGIC.len(),
            base: 0,
        })
    }

    /// The records of `buf` (a chunk's contents, a summary section) from its start; offsets
    /// are reported from `base`.
    pub fn of_section(buf: &'a [u8], base: usize) -> Self {
        Self { buf, at: 0, base }
    }
}

impl<'a> Iterator for Records<'a> {
    type Item = Result<mcap::records::Record<'a>, String>;

    fn next(&mut self) -> Option<Self::Item> {
        let start = self.at;
        if start >= self.buf.len() {
            return None;
        }
        // Whatever happens, this is the last record unless it is whole and sound.
        self.at = self.buf.len();
        let offset = self.base + start;
        let Some(head) = self.buf.get(start..start + 9) else {
            return Some(Err(format!(
                "the file ends inside the record at byte {offset}: it was cut short"
            )));
        };
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        let body = usize::try_from(len)
            .ok()
            .and_then(|n| self.buf.get(start + 9..(start + 9).checked_add(n)?));
        let Some(body) = body else {
            return Some(Err(format!(
                "the record at byte {offset} (opcode {op:#04x}) claims {len} bytes, past the end \
                 of the file: it was cut short or its length is damaged"
            )));
        };
        if let Err(e) = fields_fit(op, body) {
            return Some(Err(format!(
                "the record at byte {offset} (opcode {op:#04x}, {len} bytes) is damaged: {e}"
            )));
        }
        const FOOTER: u8 = 0x02;
        if op != FOOTER {
            self.at = start + 9 + body.len();
        }
        Some(mcap::parse_record(op, body).map_err(|e| {
            format!("the record at byte {offset} (opcode {op:#04x}) does not parse: {e}")
        }))
    }
}

/// A record's body read field by field, each length checked against what is left.
struct Fields<'a> {
    body: &'a [u8],
    at: usize,
}

impl Fields<'_> {
    fn skip(&mut self, n: usize) -> Result<(), String> {
        if self.body.len() - self.at < n {
            return Err(format!(
                "its fixed fields end at byte {} of {}",
                self.at + n,
                self.body.len()
            ));
        }
        self.at += n;
        Ok(())
    }

    /// A field of `width` length bytes and that many bytes after them; returns the length.
    fn sized(&mut self, width: usize) -> Result<usize, String> {
        let field = self.at;
        self.skip(width)?;
        let mut le = [0_u8; 8];
        le[..width].copy_from_slice(&self.body[field..field + width]);
        let n = u64::from_le_bytes(le);
        let left = self.body.len() - self.at;
        match usize::try_from(n) {
            Ok(n) if n <= left => {
                self.at += n;
                Ok(n)
            }
            _ => Err(format!(
                "a length of {n} bytes at byte {field} overruns the {left} bytes left"
            )),
        }
    }

    /// A string: a 32-bit length and its bytes.
    fn string(&mut self) -> Result<(), String> {
        self.sized(4).map(drop)
    }

    /// A map of strings to strings: a 32-bit byte length, then key and value strings.
    fn string_map(&mut self) -> Result<(), String> {
        let n = self.sized(4)?;
        let mut inner = Fields {
            body: &self.body[self.at - n..self.at],
            at: 0,
        };
        while inner.at < inner.body.len() {
            inner.string()?;
            inner.string()?;
        }
        Ok(())
    }
}

/// Checks the length fields of an MCAP record's body (opcode `op`) against the body. Records
/// without such fields (messages, footers, summary offsets, data ends) and unknown opcodes
/// pass; the parser and the caller judge them.
fn fields_fit(op: u8, body: &[u8]) -> Result<(), String> {
    let mut f = Fields { body, at: 0 };
    match op {
        // Header: profile, library.
        0x01 => {
            f.string()?;
            f.string()?;
        }
        // Schema: id, name, encoding, data.
        0x03 => {
            f.skip(2)?;
            f.string()?;
            f.string()?;
            f.sized(4)?;
        }
        // Channel: id, schema id, topic, message encoding, metadata.
        0x04 => {
            f.skip(4)?;
            f.string()?;
            f.string()?;
            f.string_map()?;
        }
        // Chunk: start and end times, uncompressed size and CRC, compression, records.
        0x06 => {
            f.skip(28)?;
            f.string()?;
            f.sized(8)?;
        }
        // Message index: channel id, (time, offset) pairs.
        0x07 => {
            f.skip(2)?;
            f.sized(4)?;
        }
        // Chunk index: times, chunk offset and length, message index offsets and length,
        // compression, compressed and uncompressed sizes.
        0x08 => {
            f.skip(32)?;
            f.sized(4)?;
            f.skip(8)?;
            f.string()?;
            f.skip(16)?;
        }
        // Attachment: log and create times, name, media type, data, CRC.
        0x09 => {
            f.skip(16)?;
            f.string()?;
            f.string()?;
            f.sized(8)?;
            f.skip(4)?;
        }
        // Attachment index: offset, length, times, data size, name, media type.
        0x0A => {
            f.skip(40)?;
            f.string()?;
            f.string()?;
        }
        // Statistics: counts and times, then channel message counts.
        0x0B => {
            f.skip(42)?;
            f.sized(4)?;
        }
        // Metadata: name, map.
        0x0C => {
            f.string()?;
            f.string_map()?;
        }
        // Metadata index: offset, length, name.
        0x0D => {
            f.skip(16)?;
            f.string()?;
        }
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A metadata record's bytes: name `n` and one pair, with `claim` in place of the name's
    /// length when given.
    fn metadata(claim: Option<u32>) -> Vec<u8> {
        let string = |s: &str| [(s.len() as u32).to_le_bytes().as_slice(), s.as_bytes()].concat();
        let pair = [string("k"), string("v")].concat();
        let mut body = [
            string("scene"),
            (pair.len() as u32).to_le_bytes().to_vec(),
            pair,
        ]
        .concat();
        if let Some(c) = claim {
            body[..4].copy_from_slice(&c.to_le_bytes());
        }
        [vec![0x0C], (body.len() as u64).to_le_bytes().to_vec(), body].concat()
    }

    #[test]
    fn sound_records_parse_and_overrunning_lengths_are_damage() {
        let good = metadata(None);
        let records: Vec<_> = Records::of_section(&good, 0).collect();
        assert!(
            matches!(&records[..], [Ok(mcap::records::Record::Metadata(m))] if m.name == "scene" && m.metadata["k"] == "v"),
            "{records:?}"
        );
        // The name's length damaged to nearly 4 GiB: refused before the parser reserves it.
        let bad = metadata(Some(0xffff_fff0));
        let e = Records::of_section(&bad, 100).next().unwrap().unwrap_err();
        assert!(
            e.contains("byte 100") && e.contains("4294967280") && e.contains("overruns"),
            "{e}"
        );
        // A map key inside it.
        let mut bad = metadata(None);
        let key = 9 + 9 + 4;
        bad[key..key + 4].copy_from_slice(&0x7fff_ffff_u32.to_le_bytes());
        let e = Records::of_section(&bad, 0).next().unwrap().unwrap_err();
        assert!(e.contains("2147483647"), "{e}");
        // A record cut short, and a file cut inside its magic.
        let e = Records::of_section(&good[..good.len() - 1], 0)
            .next()
            .unwrap()
            .unwrap_err();
        assert!(e.contains("past the end"), "{e}");
        let e = Records::of_section(&good[..5], 0)
            .next()
            .unwrap()
            .unwrap_err();
        assert!(e.contains("inside the record"), "{e}");
        assert!(Records::of_file(&mcap::MAGIC[..3]).is_err_and(|e| e.contains("cut short")));
        assert!(Records::of_file(b"PK\x03\x04").is_err_and(|e| e.contains("magic")));
        // After an error, nothing more.
        let mut twice = bad.clone();
        twice.extend_from_slice(&good);
        assert_eq!(Records::of_section(&twice, 0).count(), 1);
    }
}
