//! Seeded mutation testing of the readers (issue 16 item 2): a small deterministic mutator for
//! text files (bit flips, random bytes, truncation at line and field boundaries, deleted /
//! duplicated / swapped lines, swapped fields, huge numbers), MCAP files (record-aware: truncation
//! at every record boundary, deleted / duplicated / swapped records, corrupt record lengths and
//! opcodes) and PNG files (chunk-aware, with or without a fixed CRC), and a case runner that calls
//! a reader on each mutated copy of a dataset folder inside `catch_unwind`, on a worker thread
//! with a time bound, and checks every rejection: one line, naming the file, and a line number
//! (text) or a topic / message index (MCAP) where the error is about one place of the file.
//!
//! No external property-testing crate: a case is fully determined by its 64-bit seed, printed
//! with every violation (`ROOTVIO_MUTATION_REPLAY=<format>:<case index>`, with the same
//! `ROOTVIO_MUTATION_SEED`, reruns it).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

// ---------------------------------------------------------------- RNG

/// SplitMix64: tiny, seedable, good enough to pick mutations.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }

    /// A random element.
    pub fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T {
        &v[self.below(v.len())]
    }

    /// `n` random bytes.
    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next_u64() as u8).collect()
    }
}

/// Seed of case `index` of format `format` in a run seeded with `base`.
pub fn case_seed(base: u64, format: &str, index: usize) -> u64 {
    let mut h = base ^ 0xcbf2_9ce4_8422_2325;
    for b in format.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    let mut r = Rng::new(h ^ (index as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    r.next_u64()
}

// ---------------------------------------------------------------- text mutations

/// Values that replace a number: huge, negative, zero, not-a-number, out of every integer range.
pub const HUGE: &[&str] = &[
    "1e300",
    "-1e300",
    "1e309",
    "-1",
    "0",
    "-0",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775807",
    "-9223372036854775808",
    "99999999999999999999",
    "4294967295",
    "4294967296",
    "2147483648",
    "65536",
    "1e-320",
    "0x10",
    "1.5.5",
    "",
];

/// Byte offsets just after each `\n` (line starts), plus 0 and the end.
fn line_starts(b: &[u8]) -> Vec<usize> {
    let mut v = vec![0];
    v.extend(
        b.iter()
            .enumerate()
            .filter(|(_, c)| **c == b'\n')
            .map(|(i, _)| i + 1),
    );
    if *v.last().unwrap_or(&0) != b.len() {
        v.push(b.len());
    }
    v.dedup();
    v
}

/// The lines of `b` (each with its `\n`, the last one maybe without).
fn split_lines(b: &[u8]) -> Vec<Vec<u8>> {
    let s = line_starts(b);
    s.windows(2).map(|w| b[w[0]..w[1]].to_vec()).collect()
}

/// Every structural boundary of a text file: line starts, line ends before `\n`, and field
/// separators (`,`, `:`, runs of spaces / tabs).
pub fn text_boundaries(b: &[u8]) -> Vec<usize> {
    let mut v = Vec::new();
    for (i, &c) in b.iter().enumerate() {
        match c {
            b'\n' => {
                v.push(i);
                v.push(i + 1);
            }
            b',' | b':' | b'[' | b']' | b'{' | b'}' => {
                v.push(i);
                v.push(i + 1);
            }
            b' ' | b'\t' if i > 0 && !matches!(b[i - 1], b' ' | b'\t') => v.push(i),
            _ => {}
        }
    }
    v.push(0);
    v.push(b.len());
    v.sort_unstable();
    v.dedup();
    v
}

/// Spans of number-like tokens (digits, sign, point, exponent).
fn number_spans(b: &[u8]) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit()
            || (matches!(b[i], b'-' | b'+' | b'.') && b.get(i + 1).is_some_and(u8::is_ascii_digit))
        {
            let s = i;
            while i < b.len()
                && (b[i].is_ascii_digit() || matches!(b[i], b'-' | b'+' | b'.' | b'e' | b'E'))
            {
                i += 1;
            }
            v.push((s, i));
        } else {
            i += 1;
        }
    }
    v
}

/// Field spans of one line: separated by commas, or by whitespace.
fn field_spans(line: &[u8]) -> Vec<(usize, usize)> {
    let comma = line.contains(&b',');
    let is_sep = |c: u8| {
        if comma {
            c == b','
        } else {
            c == b' ' || c == b'\t'
        }
    };
    let end = line
        .iter()
        .rposition(|&c| c != b'\n' && c != b'\r')
        .map_or(0, |p| p + 1);
    let mut v = Vec::new();
    let mut s = 0;
    for (i, &c) in line[..end].iter().chain(std::iter::once(&b',')).enumerate() {
        if i == end || is_sep(c) {
            if i > s {
                v.push((s, i));
            }
            s = i + 1;
        }
    }
    v
}

/// Flips one random bit of the (non-empty) `b`.
fn flip_bit(b: &mut [u8], rng: &mut Rng) -> String {
    let i = rng.below(b.len());
    let bit = rng.below(8);
    b[i] ^= 1 << bit;
    format!("flip bit {bit} of byte {i}")
}

/// Overwrites 1 to `max` bytes of the (non-empty) `b` at a random place with random bytes.
fn replace_random(b: &mut [u8], rng: &mut Rng, max: usize) -> String {
    let n = b.len();
    let i = rng.below(n);
    let k = 1 + rng.below(max.min(n - i));
    let r = rng.bytes(k);
    b[i..i + k].copy_from_slice(&r);
    format!("replace {k} bytes at {i} with random bytes")
}

/// Applies one random text mutation; returns its description.
pub fn mutate_text(b: &mut Vec<u8>, rng: &mut Rng) -> String {
    let n = b.len();
    let op = rng.below(22);
    match op {
        0 | 1 if n > 0 => flip_bit(b, rng),
        2 if n > 0 => replace_random(b, rng, 8),
        3 => {
            let i = rng.below(n + 1);
            let k = 1 + rng.below(16);
            let r = rng.bytes(k);
            b.splice(i..i, r);
            format!("insert {k} random bytes at {i}")
        }
        4..=6 => {
            let bs = text_boundaries(b);
            let at = *rng.pick(&bs);
            b.truncate(at);
            format!("truncate at boundary {at}")
        }
        7 => {
            let at = rng.below(n + 1);
            b.truncate(at);
            format!("truncate at byte {at}")
        }
        8 | 9 => {
            let mut l = split_lines(b);
            if l.is_empty() {
                return "delete line (empty file)".into();
            }
            let i = rng.below(l.len());
            l.remove(i);
            *b = l.concat();
            format!("delete line {}", i + 1)
        }
        10 => {
            let mut l = split_lines(b);
            if l.is_empty() {
                return "duplicate line (empty file)".into();
            }
            let i = rng.below(l.len());
            let mut d = l[i].clone();
            if d.last() != Some(&b'\n') {
                d.push(b'\n');
            }
            l.insert(i, d);
            *b = l.concat();
            format!("duplicate line {}", i + 1)
        }
        11 => {
            let mut l = split_lines(b);
            if l.len() < 2 {
                return "swap lines (too short)".into();
            }
            let i = rng.below(l.len() - 1);
            let j = if rng.chance(0.5) {
                i + 1
            } else {
                rng.below(l.len())
            };
            for k in [i, j] {
                if l[k].last() != Some(&b'\n') {
                    l[k].push(b'\n');
                }
            }
            l.swap(i, j);
            *b = l.concat();
            format!("swap lines {} and {}", i + 1, j + 1)
        }
        12 | 13 => {
            let mut l = split_lines(b);
            if l.is_empty() {
                return "swap fields (empty file)".into();
            }
            let i = rng.below(l.len());
            let f = field_spans(&l[i]);
            if f.len() < 2 {
                return format!("swap fields of line {} (one field)", i + 1);
            }
            let (x, y) = (rng.below(f.len()), rng.below(f.len()));
            let (x, y) = (x.min(y), x.max(y));
            if x == y {
                return format!("swap field {x} with itself on line {}", i + 1);
            }
            let line = &l[i];
            let (a, c) = (f[x], f[y]);
            let mut out = line[..a.0].to_vec();
            out.extend_from_slice(&line[c.0..c.1]);
            out.extend_from_slice(&line[a.1..c.0]);
            out.extend_from_slice(&line[a.0..a.1]);
            out.extend_from_slice(&line[c.1..]);
            l[i] = out;
            *b = l.concat();
            format!("swap fields {} and {} of line {}", x + 1, y + 1, i + 1)
        }
        14..=16 => {
            let spans = number_spans(b);
            if spans.is_empty() {
                return "huge number (no number)".into();
            }
            let (s, e) = *rng.pick(&spans);
            let v = *rng.pick(HUGE);
            b.splice(s..e, v.bytes());
            format!("replace number at {s} with '{v}'")
        }
        17 => {
            let mut l = split_lines(b);
            if l.is_empty() {
                return "delete field (empty file)".into();
            }
            let i = rng.below(l.len());
            let f = field_spans(&l[i]);
            if f.is_empty() {
                return "delete field (no field)".into();
            }
            let (s, e) = *rng.pick(&f);
            let e = (e + 1).min(l[i].len());
            let e = if l[i][e - 1] == b'\n' { e - 1 } else { e };
            l[i].drain(s..e);
            *b = l.concat();
            format!("delete a field of line {}", i + 1)
        }
        18 => {
            let mut l = split_lines(b);
            let i = rng.below(l.len() + 1);
            let junk: &[&[u8]] = &[
                b"\n",
                b"#\n",
                b",,,,\n",
                b"   \t \n",
                b"\xef\xbb\xbf\n",
                b"\0\0\0\n",
                b"\r\n",
                b"- - -\n",
                b"{]\n",
                b"key: [1, 2\n",
            ];
            let j = *rng.pick(junk);
            l.insert(i, j.to_vec());
            *b = l.concat();
            format!(
                "insert junk line {:?} before line {}",
                String::from_utf8_lossy(j),
                i + 1
            )
        }
        19 => {
            let k = rng.below(4);
            match k {
                0 => {
                    b.clear();
                    "empty file".into()
                }
                1 => {
                    let k = 1 + rng.below(512);
                    *b = rng.bytes(k);
                    "replace the file with random bytes".into()
                }
                2 => {
                    let c = b.clone();
                    b.extend_from_slice(&c);
                    "file twice".into()
                }
                _ => {
                    let i = rng.below(n + 1);
                    let long = vec![b'7'; 70_000];
                    b.splice(i..i, long);
                    format!("insert a 70000-byte run at {i}")
                }
            }
        }
        20 => {
            // line ends: CRLF, CR only, or none
            let k = rng.below(3);
            let s: Vec<u8> = match k {
                0 => b
                    .iter()
                    .flat_map(|&c| {
                        if c == b'\n' {
                            vec![b'\r', b'\n']
                        } else {
                            vec![c]
                        }
                    })
                    .collect(),
                1 => b
                    .iter()
                    .map(|&c| if c == b'\n' { b'\r' } else { c })
                    .collect(),
                _ => b.iter().copied().filter(|&c| c != b'\n').collect(),
            };
            *b = s;
            ["CRLF line ends", "CR line ends", "no line ends"][k].into()
        }
        _ => {
            // a digit of a number replaced by another (a plausible but wrong value)
            let spans = number_spans(b);
            if spans.is_empty() {
                return "change digit (no number)".into();
            }
            let (s, e) = *rng.pick(&spans);
            let i = s + rng.below(e - s);
            let old = b[i];
            b[i] = *rng.pick(b"0123456789-.e");
            format!("byte {i} '{}' -> '{}'", old as char, b[i] as char)
        }
    }
}

// ---------------------------------------------------------------- MCAP mutations

/// Record spans of an MCAP file: (start, opcode, body length as written), after the 8-byte magic;
/// parsing stops at the first record that does not fit.
pub fn mcap_records(b: &[u8]) -> Vec<(usize, u8, u64)> {
    let mut v = Vec::new();
    let mut i = 8usize;
    while i + 9 <= b.len() {
        let op = b[i];
        let len = u64::from_le_bytes(b[i + 1..i + 9].try_into().unwrap_or([0; 8]));
        let end = (i as u64 + 9).saturating_add(len);
        if end > b.len() as u64 {
            break;
        }
        v.push((i, op, len));
        i = end as usize;
    }
    v
}

/// Applies one random MCAP mutation (record-aware, or plain bytes); returns its description.
/// `huge_lengths`: also set record lengths to large values (up to the reader's limit).
pub fn mutate_mcap(b: &mut Vec<u8>, rng: &mut Rng, huge_lengths: bool) -> String {
    let recs = mcap_records(b);
    if recs.is_empty() || rng.chance(0.2) {
        return mutate_bytes(b, rng);
    }
    let r = rng.below(recs.len());
    let (start, op, len) = recs[r];
    let end = start + 9 + len as usize;
    match rng.below(9) {
        0 | 1 => {
            // truncate at a record boundary or inside a record header
            let at = match rng.below(3) {
                0 => start,
                1 => start + 1 + rng.below(8),
                _ => end,
            };
            b.truncate(at);
            format!("truncate at byte {at} (record {r}, opcode {op:#04x})")
        }
        2 => {
            b.drain(start..end);
            format!("delete record {r} (opcode {op:#04x})")
        }
        3 => {
            let rec = b[start..end].to_vec();
            b.splice(end..end, rec);
            format!("duplicate record {r} (opcode {op:#04x})")
        }
        4 if r + 1 < recs.len() => {
            let (s2, _, l2) = recs[r + 1];
            let e2 = s2 + 9 + l2 as usize;
            let a = b[start..end].to_vec();
            let c = b[s2..e2].to_vec();
            let mut out = b[..start].to_vec();
            out.extend(c);
            out.extend(a);
            out.extend_from_slice(&b[e2..]);
            *b = out;
            format!("swap records {r} and {}", r + 1)
        }
        5 => {
            let choices: Vec<u64> = if huge_lengths {
                vec![
                    0,
                    len.wrapping_sub(1),
                    len + 1,
                    len * 2 + 7,
                    u64::MAX,
                    1 << 40,
                    1 << 20,
                ]
            } else {
                vec![0, len.wrapping_sub(1), len + 1, len + 9, u64::MAX, 1 << 40]
            };
            let v = *rng.pick(&choices);
            b[start + 1..start + 9].copy_from_slice(&v.to_le_bytes());
            format!("record {r} (opcode {op:#04x}) length {len} -> {v}")
        }
        6 => {
            let v = rng.next_u64() as u8;
            b[start] = v;
            format!("record {r} opcode {op:#04x} -> {v:#04x}")
        }
        7 if len >= 4 => {
            // a u32 length prefix / count inside the body set to a large value
            let at = start + 9 + rng.below(len as usize - 3);
            let v: u32 = *rng.pick(&[u32::MAX, 0x7fff_ffff, 0x0100_0000, 0, 1]);
            b[at..at + 4].copy_from_slice(&v.to_le_bytes());
            format!("u32 at byte {at} (record {r}, opcode {op:#04x}) -> {v}")
        }
        _ if len > 0 => {
            let at = start + 9 + rng.below(len as usize);
            let bit = rng.below(8);
            b[at] ^= 1 << bit;
            format!("flip bit {bit} of byte {at} (record {r}, opcode {op:#04x})")
        }
        _ => mutate_bytes(b, rng),
    }
}

/// Decodes the messages of an MCAP, mutates one of them (its CDR payload: bit flips, truncation,
/// a u32 length / size set to a huge value, an f64 set to NaN / inf / 1e300; or its time, or drops
/// or duplicates it) and writes a new, structurally valid MCAP with them (so that the CRCs match
/// and the mutation reaches the message decoders). `None` when the file does not decode.
pub fn mutate_mcap_messages(b: &[u8], rng: &mut Rng) -> Option<(Vec<u8>, String)> {
    let mut msgs: Vec<mcap::Message<'_>> = mcap::MessageStream::new(b)
        .ok()?
        .collect::<Result<_, _>>()
        .ok()?;
    if msgs.is_empty() {
        return None;
    }
    let i = rng.below(msgs.len());
    let topic = msgs[i].channel.topic.clone();
    let desc = match rng.below(8) {
        0 => {
            msgs.remove(i);
            format!("drop message {i} ({topic})")
        }
        1 => {
            let m = msgs[i].clone();
            msgs.insert(i, m);
            format!("duplicate message {i} ({topic})")
        }
        2 => {
            let d = msgs[i].data.to_mut();
            let at = rng.below(d.len() + 1);
            d.truncate(at);
            format!("truncate message {i} ({topic}) at byte {at}")
        }
        3 | 4 => {
            let d = msgs[i].data.to_mut();
            if d.len() < 8 {
                return None;
            }
            let at = 4 * rng.below(d.len() / 4 - 1);
            let v: u32 = *rng.pick(&[u32::MAX, 0x7fff_ffff, 0x8000_0000, 0x0100_0000, 0, 1, 65536]);
            d[at..at + 4].copy_from_slice(&v.to_le_bytes());
            format!("message {i} ({topic}): u32 at byte {at} -> {v}")
        }
        5 => {
            let d = msgs[i].data.to_mut();
            if d.len() < 16 {
                return None;
            }
            let at = 4 + 8 * rng.below((d.len() - 4) / 8 - 1);
            let v: f64 = *rng.pick(&[f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300, -1e300]);
            d[at..at + 8].copy_from_slice(&v.to_le_bytes());
            format!("message {i} ({topic}): f64 at byte {at} -> {v}")
        }
        6 => {
            let d = msgs[i].data.to_mut();
            if d.is_empty() {
                return None;
            }
            let at = rng.below(d.len());
            let bit = rng.below(8);
            d[at] ^= 1 << bit;
            format!("message {i} ({topic}): flip bit {bit} of byte {at}")
        }
        _ => {
            let v: u64 = *rng.pick(&[0, u64::MAX, 1, msgs[i].log_time / 2]);
            msgs[i].log_time = v;
            msgs[i].publish_time = v;
            format!("message {i} ({topic}): log time -> {v}")
        }
    };
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::Cursor::new(Vec::new()))
        .ok()?;
    for m in &msgs {
        w.write(m).ok()?;
    }
    w.finish().ok()?;
    Some((w.into_inner().into_inner(), desc))
}

/// Plain byte mutations of a binary file.
pub fn mutate_bytes(b: &mut Vec<u8>, rng: &mut Rng) -> String {
    let n = b.len();
    match rng.below(5) {
        0 | 1 if n > 0 => flip_bit(b, rng),
        2 if n > 0 => replace_random(b, rng, 16),
        3 => {
            let at = rng.below(n + 1);
            b.truncate(at);
            format!("truncate at byte {at}")
        }
        _ => {
            let i = rng.below(n + 1);
            let k = 1 + rng.below(64);
            let r = rng.bytes(k);
            b.splice(i..i, r);
            format!("insert {k} random bytes at {i}")
        }
    }
}

// ---------------------------------------------------------------- PNG mutations

fn crc32(data: &[u8]) -> u32 {
    static TABLE: OnceLock<[u32; 256]> = OnceLock::new();
    let t = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (n, e) in t.iter_mut().enumerate() {
            let mut c = n as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            *e = c;
        }
        t
    });
    let mut c = !0u32;
    for &b in data {
        c = t[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

/// Chunk spans of a PNG: (start, data length, type).
pub fn png_chunks(b: &[u8]) -> Vec<(usize, usize, [u8; 4])> {
    let mut v = Vec::new();
    let mut i = 8usize;
    while i + 12 <= b.len() {
        let len = u32::from_be_bytes(b[i..i + 4].try_into().unwrap_or([0; 4])) as usize;
        let ty: [u8; 4] = b[i + 4..i + 8].try_into().unwrap_or([0; 4]);
        if i + 12 + len > b.len() {
            break;
        }
        v.push((i, len, ty));
        i += 12 + len;
    }
    v
}

/// Applies one random PNG mutation (chunk-aware, with the CRC fixed or not).
pub fn mutate_png(b: &mut Vec<u8>, rng: &mut Rng) -> String {
    let chunks = png_chunks(b);
    if chunks.is_empty() || rng.chance(0.15) {
        return mutate_bytes(b, rng);
    }
    let c = rng.below(chunks.len());
    let (start, len, ty) = chunks[c];
    let end = start + 12 + len;
    let name = String::from_utf8_lossy(&ty).into_owned();
    let fix_crc = |b: &mut Vec<u8>| {
        let crc = crc32(&b[start + 4..start + 8 + len]);
        b[start + 8 + len..start + 12 + len].copy_from_slice(&crc.to_be_bytes());
    };
    match rng.below(6) {
        0 => {
            let at = if rng.chance(0.5) { start } else { end };
            b.truncate(at);
            format!("truncate at byte {at} (chunk {c} {name})")
        }
        1 => {
            b.drain(start..end);
            format!("delete chunk {c} {name}")
        }
        2 => {
            let ch = b[start..end].to_vec();
            b.splice(end..end, ch);
            format!("duplicate chunk {c} {name}")
        }
        3 if &ty == b"IHDR" && len >= 13 => {
            // width, height, bit depth, colour type with a valid CRC
            let d = start + 8;
            let what = match rng.below(4) {
                0 => {
                    let v: u32 = *rng.pick(&[0, 1, 0x7fff_ffff, 0xffff_ffff, 100_000]);
                    b[d..d + 4].copy_from_slice(&v.to_be_bytes());
                    format!("width {v}")
                }
                1 => {
                    let v: u32 = *rng.pick(&[0, 1, 0x7fff_ffff, 0xffff_ffff, 100_000]);
                    b[d + 4..d + 8].copy_from_slice(&v.to_be_bytes());
                    format!("height {v}")
                }
                2 => {
                    b[d + 8] = *rng.pick(&[1, 2, 4, 8, 16, 3, 0]);
                    format!("bit depth {}", b[d + 8])
                }
                _ => {
                    b[d + 9] = *rng.pick(&[0, 2, 3, 4, 6, 1, 7]);
                    format!("colour type {}", b[d + 9])
                }
            };
            fix_crc(b);
            format!("IHDR {what} (CRC fixed)")
        }
        _ if len > 0 => {
            let at = start + 8 + rng.below(len);
            let bit = rng.below(8);
            b[at] ^= 1 << bit;
            let fixed = rng.chance(0.7);
            if fixed {
                fix_crc(b);
            }
            format!(
                "flip bit {bit} of byte {at} (chunk {c} {name}{})",
                if fixed { ", CRC fixed" } else { "" }
            )
        }
        _ => mutate_bytes(b, rng),
    }
}

// ---------------------------------------------------------------- cases

/// How a file is mutated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Line-oriented text (csv, txt, YAML, JSON).
    Text,
    /// An MCAP recording.
    Mcap,
    /// A PNG image.
    Png,
}

/// A file of a fixture that may be mutated, with its relative weight.
#[derive(Clone, Debug)]
pub struct Mutable {
    /// Relative to the fixture root.
    pub rel: PathBuf,
    /// How to mutate it.
    pub kind: Kind,
    /// Relative weight of picking it.
    pub weight: u32,
}

/// A reader's verdict on one input: `Ok` (accepted) or the rejection(s), plus every warning /
/// recoverable fault message (checked like errors, do not make a rejection).
#[derive(Debug, Default)]
pub struct Verdict {
    /// Errors that made the reader reject the input (empty: accepted).
    pub errors: Vec<String>,
    /// Other messages the reader produced (lint errors, faults), checked for their form too.
    pub messages: Vec<String>,
}

/// A reader under test: reads the (mutated) folder at `root`.
pub type ReadFn = Arc<dyn Fn(&Path) -> Verdict + Send + Sync>;

/// One fixture of a format: a folder and the files to mutate.
#[derive(Clone)]
pub struct Fixture {
    /// Short name (`sim`, `real-udel_gore_stereo`, ...).
    pub name: String,
    /// Its folder; every case is a shadow copy (symlinks) of it with one file replaced.
    pub root: PathBuf,
    /// Files that may be mutated.
    pub files: Vec<Mutable>,
    /// The reader.
    pub read: ReadFn,
    /// Whether the reader must accept the unmutated fixture (false: a recording that is
    /// rejected as a whole, e.g. an MCAP without a usable camera topic).
    pub baseline_ok: bool,
    /// Relative share of the cases that use this fixture.
    pub share: usize,
}

/// Results of a run over one format.
#[derive(Debug, Default)]
pub struct Stats {
    /// Format name.
    pub format: String,
    /// Cases run.
    pub cases: usize,
    /// Accepted inputs.
    pub accepted: usize,
    /// Rejected inputs.
    pub rejected: usize,
    /// Cases that panicked (anywhere, including reader threads).
    pub panics: usize,
    /// Cases that did not finish within the bound.
    pub hangs: usize,
    /// Per-case wall times, ms.
    pub times_ms: Vec<f64>,
    /// Violations: panics, hangs, malformed messages, with the case seed.
    pub violations: Vec<String>,
    /// File-level rejections without a line / message index, normalized, with counts (for review).
    pub unlocated: BTreeMap<String, usize>,
    /// Errors checked.
    pub messages_checked: usize,
    /// Unmutated fixtures that a reader rejected (must be none).
    pub baseline_failures: Vec<String>,
    /// The slowest case: time (ms) and description.
    pub slowest: (f64, String),
}

impl Stats {
    /// Median and max case time, ms.
    pub fn p50_max(&self) -> (f64, f64) {
        let mut t = self.times_ms.clone();
        t.sort_by(|a, b| a.total_cmp(b));
        let p50 = t.get(t.len() / 2).copied().unwrap_or(0.0);
        (p50, t.last().copied().unwrap_or(0.0))
    }
}

/// A table of stats (one row per format).
pub fn table(all: &[Stats]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<12} {:>7} {:>9} {:>9} {:>7} {:>6} {:>8} {:>8} {:>9}",
        "format", "cases", "accepted", "rejected", "panics", "hangs", "p50 ms", "max ms", "msgs"
    );
    for st in all {
        let (p50, max) = st.p50_max();
        let _ = writeln!(
            s,
            "{:<12} {:>7} {:>9} {:>9} {:>7} {:>6} {:>8.2} {:>8.1} {:>9}",
            st.format,
            st.cases,
            st.accepted,
            st.rejected,
            st.panics,
            st.hangs,
            p50,
            max,
            st.messages_checked
        );
    }
    s
}

static PANICS: Mutex<Vec<String>> = Mutex::new(Vec::new());
static PANIC_COUNT: AtomicUsize = AtomicUsize::new(0);
/// Serializes runs (panic attribution is global).
static RUN: Mutex<()> = Mutex::new(());

fn install_hook() {
    static ONCE: OnceLock<()> = OnceLock::new();
    ONCE.get_or_init(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            default(info);
            let thread = std::thread::current().name().unwrap_or("?").to_string();
            let msg = info
                .payload()
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| info.payload().downcast_ref::<String>().cloned())
                .unwrap_or_default();
            let loc = info
                .location()
                .map(|l| format!("{}:{}", l.file(), l.line()))
                .unwrap_or_default();
            PANIC_COUNT.fetch_add(1, Ordering::SeqCst);
            if let Ok(mut v) = PANICS.lock() {
                v.push(format!("panic in thread '{thread}' at {loc}: {msg}"));
            }
        }));
    });
}

/// Makes `dst` a shadow copy of `src`: the same folders, every file a symlink to the original.
pub fn shadow(src: &Path, dst: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dst)?;
    for e in std::fs::read_dir(src)? {
        let e = e?;
        let p = e.path();
        let q = dst.join(e.file_name());
        let meta = std::fs::metadata(&p)?;
        if meta.is_dir() {
            shadow(&p, &q)?;
        } else {
            std::os::unix::fs::symlink(&p, &q)?;
        }
    }
    Ok(())
}

/// Checks one message: one line, names a file under `root` (or the mutated file), and whether
/// it carries a location (`file:LINE`, `line N`, a topic / message index).
fn check_message(
    msg: &str,
    root: &Path,
    mutated: &Path,
    stats: &mut Stats,
    case: &str,
    is_error: bool,
) {
    stats.messages_checked += 1;
    if msg.contains('\n') || msg.contains('\r') {
        stats
            .violations
            .push(format!("{case}: message is not one line: {msg:?}"));
        return;
    }
    let root_s = root.display().to_string();
    let name = mutated
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    if !msg.contains(&root_s) && !msg.contains(&name) {
        stats.violations.push(format!(
            "{case}: message names no file of the dataset: {msg:?}"
        ));
        return;
    }
    if !is_error {
        return;
    }
    let located = has_line(msg) || msg.contains("message index") || msg.contains("good messages");
    if !located {
        let norm = normalize(&msg.replace(&root_s, "<root>"));
        *stats.unlocated.entry(norm).or_insert(0) += 1;
    }
}

/// True when `msg` has `:N:` / `:N` after a file name, or `line N`.
fn has_line(msg: &str) -> bool {
    let b = msg.as_bytes();
    let mut i = 0;
    while let Some(p) = msg[i..].find(':') {
        let s = i + p + 1;
        let mut e = s;
        while e < b.len() && b[e].is_ascii_digit() {
            e += 1;
        }
        if e > s && (e == b.len() || matches!(b[e], b':' | b' ' | b')' | b',')) {
            // a `path.ext:N` location (not `12:34` inside a message)
            let before = &msg[..i + p];
            if before
                .rsplit(['/', ' '])
                .next()
                .is_some_and(|w| w.contains('.'))
            {
                return true;
            }
        }
        i = s;
    }
    msg.contains(" line ") || msg.contains("(line ")
}

/// Digits → `N`, quoted values → `'…'`, so that similar messages group.
fn normalize(s: &str) -> String {
    let mut out = String::new();
    let mut in_q = false;
    let mut last_n = false;
    for c in s.chars() {
        if c == '\'' {
            if !in_q {
                out.push_str("'…'");
            }
            in_q = !in_q;
            continue;
        }
        if in_q {
            continue;
        }
        if c.is_ascii_digit() {
            if !last_n {
                out.push('N');
            }
            last_n = true;
            continue;
        }
        last_n = false;
        out.push(c);
    }
    out
}

/// Runs `n` cases of one format over its fixtures (picked round-robin), seeds derived from
/// `base`; `only` replays just the case with that index. Each case: a shadow copy of the fixture
/// with one to three mutations applied to one of its files (text files in one out of four cases
/// truncated at the next boundary of a sweep over every structural boundary), the reader called
/// on a worker thread inside `catch_unwind`, bounded by `timeout`.
pub fn run_format(
    format: &str,
    fixtures: &[Fixture],
    n: usize,
    base: u64,
    timeout: Duration,
    scratch: &Path,
    only: Option<u64>,
) -> Stats {
    install_hook();
    let _guard = RUN.lock().unwrap_or_else(|e| e.into_inner());
    let mut st = Stats {
        format: format.to_string(),
        ..Stats::default()
    };
    // the unmutated fixtures must be accepted, with well-formed messages
    for fx in fixtures {
        let v = (fx.read)(&fx.root);
        if fx.baseline_ok && !v.errors.is_empty() {
            st.baseline_failures
                .push(format!("{format} fixture {}: {:?}", fx.name, v.errors));
        }
    }
    // the boundary sweep per fixture: (file, boundary) for every text file
    let mut sweep: Vec<Vec<(usize, usize)>> = vec![Vec::new(); fixtures.len()];
    for (fi, fx) in fixtures.iter().enumerate() {
        for (mi, m) in fx.files.iter().enumerate() {
            if m.kind == Kind::Text
                && let Ok(b) = std::fs::read(fx.root.join(&m.rel))
            {
                let bs = text_boundaries(&b);
                // at most 200 boundaries per file, evenly spread
                let step = bs.len().div_ceil(200).max(1);
                sweep[fi].extend(bs.iter().step_by(step).map(|&x| (mi, x)));
            }
        }
    }
    let mut sweep_next = vec![0usize; fixtures.len()];
    let order: Vec<usize> = fixtures
        .iter()
        .enumerate()
        .flat_map(|(k, f)| std::iter::repeat_n(k, f.share.max(1)))
        .collect();
    let total = match only {
        Some(r) => n.max(r as usize + 1),
        None => n,
    };
    for i in 0..total {
        let seed = case_seed(base, format, i);
        let mut rng = Rng::new(seed);
        let fi = order[i % order.len()];
        let fx = &fixtures[fi];
        // the file: one case in four truncates at the next boundary of the sweep, else by weight
        let use_sweep = i % 4 == 3 && !sweep[fi].is_empty();
        let sweep_at = use_sweep.then(|| {
            sweep_next[fi] += 1;
            sweep[fi][(sweep_next[fi] - 1) % sweep[fi].len()]
        });
        if only.is_some_and(|r| r as usize != i) {
            continue;
        }
        let dir = scratch.join(format!("{format}-{i}"));
        let _ = std::fs::remove_dir_all(&dir);
        if let Err(e) = shadow(&fx.root, &dir) {
            st.violations.push(format!(
                "{format} case {i}: cannot make the case folder: {e}"
            ));
            continue;
        }
        let (file, desc) = match sweep_at {
            Some((mi, at)) => {
                let m = &fx.files[mi];
                let mut b = std::fs::read(fx.root.join(&m.rel)).unwrap_or_default();
                b.truncate(at);
                (
                    Some((m.rel.clone(), Some(b))),
                    format!("truncate at boundary {at} (sweep)"),
                )
            }
            None => pick_and_mutate(fx, &mut rng),
        };
        let mutated = match &file {
            Some((rel, bytes)) => {
                let p = dir.join(rel);
                let _ = std::fs::remove_file(&p);
                if let Some(bytes) = bytes
                    && let Err(e) = std::fs::write(&p, bytes)
                {
                    st.violations
                        .push(format!("{format} case {i}: cannot write: {e}"));
                    continue;
                }
                p
            }
            None => dir.clone(),
        };
        let case = format!(
            "{format} case {i} seed {seed} (replay: ROOTVIO_MUTATION_REPLAY={format}:{i}) fixture {} file {}: {desc}",
            fx.name,
            file.as_ref()
                .map(|f| f.0.display().to_string())
                .unwrap_or_default()
        );
        let before = PANIC_COUNT.load(Ordering::SeqCst);
        let read = fx.read.clone();
        let (tx, rx) = std::sync::mpsc::channel();
        let d2 = dir.clone();
        let t0 = Instant::now();
        let spawned = std::thread::Builder::new()
            .name(format!("mutation-case-{i}"))
            .spawn(move || {
                let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&d2)));
                let _ = tx.send(r);
            });
        if spawned.is_err() {
            st.violations
                .push(format!("{case}: cannot spawn the case thread"));
            continue;
        }
        let result = rx.recv_timeout(timeout);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        st.cases += 1;
        st.times_ms.push(ms);
        if ms > st.slowest.0 {
            st.slowest = (ms, case.clone());
        }
        // a reader thread may still be unwinding: give it a moment before counting
        let panicked_elsewhere = || PANIC_COUNT.load(Ordering::SeqCst) > before;
        match result {
            Err(_) => {
                st.hangs += 1;
                st.violations
                    .push(format!("{case}: no result within {timeout:?} (hang)"));
                // leave the folder to the thread still reading it
                continue;
            }
            Ok(Err(_)) => {
                st.panics += 1;
                let msgs = std::mem::take(&mut *PANICS.lock().unwrap_or_else(|e| e.into_inner()));
                st.violations
                    .push(format!("{case}: PANIC: {}", msgs.join(" | ")));
            }
            Ok(Ok(v)) => {
                if panicked_elsewhere() {
                    st.panics += 1;
                    let msgs =
                        std::mem::take(&mut *PANICS.lock().unwrap_or_else(|e| e.into_inner()));
                    st.violations.push(format!(
                        "{case}: PANIC in a reader thread: {}",
                        msgs.join(" | ")
                    ));
                }
                if v.errors.is_empty() {
                    st.accepted += 1;
                } else {
                    st.rejected += 1;
                }
                for e in &v.errors {
                    check_message(e, &dir, &mutated, &mut st, &case, true);
                }
                for m in &v.messages {
                    check_message(m, &dir, &mutated, &mut st, &case, false);
                }
            }
        }
        PANICS.lock().unwrap_or_else(|e| e.into_inner()).clear();
        let _ = std::fs::remove_dir_all(&dir);
    }
    st
}

/// Picks a file of the fixture by weight and applies one to three mutations of its kind (or,
/// rarely, removes it: `None` content).
#[allow(clippy::type_complexity)]
fn pick_and_mutate(fx: &Fixture, rng: &mut Rng) -> (Option<(PathBuf, Option<Vec<u8>>)>, String) {
    let total: u32 = fx.files.iter().map(|m| m.weight).sum();
    let mut w = rng.below(total.max(1) as usize) as u32;
    let mut m = &fx.files[0];
    for f in &fx.files {
        if w < f.weight {
            m = f;
            break;
        }
        w -= f.weight;
    }
    let mut b = std::fs::read(fx.root.join(&m.rel)).unwrap_or_default();
    if rng.chance(0.01) {
        return (Some((m.rel.clone(), None)), "file removed".into());
    }
    let k = 1 + [0, 0, 0, 0, 1, 1, 2][rng.below(7)];
    let mut descs = Vec::new();
    for j in 0..k {
        descs.push(match m.kind {
            Kind::Text => mutate_text(&mut b, rng),
            // message-level only on the unmutated file: the mcap crate's in-memory reader
            // panics on some corrupt record lengths (the dataset reader bounds them)
            Kind::Mcap if j == 0 && rng.chance(0.4) => match mutate_mcap_messages(&b, rng) {
                Some((nb, d)) => {
                    b = nb;
                    d
                }
                None => mutate_mcap(&mut b, rng, false),
            },
            Kind::Mcap => mutate_mcap(&mut b, rng, false),
            Kind::Png => mutate_png(&mut b, rng),
        });
    }
    (Some((m.rel.clone(), Some(b))), descs.join("; "))
}

/// Formats the violations of a run (at most `max`), for an assertion message.
pub fn report(st: &Stats, max: usize) -> String {
    let mut s = String::new();
    for f in &st.baseline_failures {
        let _ = writeln!(s, "BASELINE: {f}");
    }
    for v in st.violations.iter().take(max) {
        let _ = writeln!(s, "{v}");
    }
    if st.violations.len() > max {
        let _ = writeln!(s, "... and {} more", st.violations.len() - max);
    }
    s
}

/// Env var: cases per format (default: the CI count).
pub const CASES_VAR: &str = "ROOTVIO_MUTATION_CASES";
/// Env var: base seed.
pub const SEED_VAR: &str = "ROOTVIO_MUTATION_SEED";
/// Env var: `<format>:<case index>` replays one case (same base seed).
pub const REPLAY_VAR: &str = "ROOTVIO_MUTATION_REPLAY";
