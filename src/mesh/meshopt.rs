//! meshoptimizer's buffer codecs, as `EXT_meshopt_compression` buffer views use them (the form
//! gltfpack writes): the vertex codec (version 0: per byte, groups of 16 deltas packed to 0, 2,
//! 4 or 8 bits with escapes, zigzag deltas between consecutive vertices), the triangle index
//! codec (versions 0 and 1: edge and vertex FIFOs of 16, free indices as zigzag varint deltas) and
//! the exponential filter. Our own decoder, written from the format (the extension's
//! specification and meshoptimizer's reference decoder); the reference test decodes what the
//! reference encoder wrote.
//!
//! Every read is bounds-checked and every malformed stream is an error message: a header that is
//! not the codec's, a stream that ends early or leaves bytes over, an invalid code. The size a
//! stream decodes to is the caller's (`count × stride`), checked against the caller's cap first.

/// The vertex codec's header (high nibble; the low one is the version).
const VERTEX_HEADER: u8 = 0xa0;
/// The index codec's header.
const INDEX_HEADER: u8 = 0xe0;
/// The vertex codec packs 16 bytes (one byte of 16 consecutive vertices) per group.
const GROUP: usize = 16;
/// The most a group can read: 8 bytes of nibbles and 16 escapes (the encoder pads the tail to
/// keep this many bytes in reach; a stream closer to its end is malformed).
const GROUP_DECODE_LIMIT: usize = 24;
/// Version 0's tail (the first vertex's bytes) is at least this long.
const TAIL_MIN_V0: usize = 32;

fn unzigzag8(v: u8) -> u8 {
    (0u8.wrapping_sub(v & 1)) ^ (v >> 1)
}

/// Decodes `count` vertices of `stride` bytes (a multiple of 4, at most 256) from `data`.
pub(super) fn decode_vertex_buffer(data: &[u8], count: usize, stride: usize) -> Result<Vec<u8>, String> {
    if stride == 0 || stride > 256 || stride % 4 != 0 {
        return Err(format!("vertex stride {stride} (a multiple of 4 up to 256)"));
    }
    let header = *data.first().ok_or("empty vertex stream")?;
    if header & 0xf0 != VERTEX_HEADER {
        return Err(format!("vertex stream header {header:#04x}, not meshoptimizer's"));
    }
    if header & 0x0f != 0 {
        return Err(format!("vertex codec version {} (EXT_meshopt_compression uses 0)", header & 0x0f));
    }
    let tail_pad = stride.max(TAIL_MIN_V0);
    if data.len() < 1 + tail_pad {
        return Err("vertex stream shorter than its tail".into());
    }
    let mut last = [0u8; 256];
    last[..stride].copy_from_slice(&data[data.len() - stride..]);
    let block_max = ((8192 / stride) & !(GROUP - 1)).min(256);
    let mut out = vec![0u8; count * stride];
    let mut pos = 1usize;
    let mut bytes = [0u8; 256];
    let mut done = 0usize;
    while done < count {
        let n = block_max.min(count - done);
        let aligned = n.div_ceil(GROUP) * GROUP;
        for k in 0..stride {
            pos = decode_bytes(data, pos, &mut bytes[..aligned])?;
            let mut p = last[k];
            for i in 0..n {
                p = unzigzag8(bytes[i]).wrapping_add(p);
                out[(done + i) * stride + k] = p;
            }
        }
        last[..stride].copy_from_slice(&out[(done + n - 1) * stride..(done + n) * stride]);
        done += n;
    }
    if data.len() - pos != tail_pad {
        return Err(format!("vertex stream has {} bytes after its data, expected {tail_pad}", data.len() - pos));
    }
    Ok(out)
}

/// One byte of `out.len()` (a multiple of 16) vertices: a header of 2 bits per group, then the
/// groups. Returns the position after them.
fn decode_bytes(data: &[u8], mut pos: usize, out: &mut [u8]) -> Result<usize, String> {
    let groups = out.len() / GROUP;
    let header_len = groups.div_ceil(4);
    let header = data.get(pos..pos + header_len).ok_or("vertex stream ends in a group header")?;
    pos += header_len;
    for g in 0..groups {
        if data.len() - pos < GROUP_DECODE_LIMIT {
            return Err("vertex stream ends inside its groups".into());
        }
        let bits = [0usize, 2, 4, 8][(header[g / 4] >> ((g % 4) * 2)) as usize & 3];
        let dst = &mut out[g * GROUP..(g + 1) * GROUP];
        match bits {
            0 => dst.fill(0),
            8 => {
                dst.copy_from_slice(&data[pos..pos + GROUP]);
                pos += GROUP;
            }
            _ => {
                // Packed values, most significant first; the all-ones value escapes to a byte
                // that follows the packed ones.
                let packed = GROUP * bits / 8;
                let mut extra = pos + packed;
                let escape = (1u8 << bits) - 1;
                for (i, d) in dst.iter_mut().enumerate() {
                    let byte = data[pos + i * bits / 8];
                    let shift = 8 - bits - (i * bits) % 8;
                    let v = (byte >> shift) & escape;
                    *d = if v == escape {
                        let e = *data.get(extra).ok_or("vertex stream ends in an escape")?;
                        extra += 1;
                        e
                    } else {
                        v
                    };
                }
                pos = extra;
            }
        }
    }
    Ok(pos)
}

/// Decodes `count` triangle indices (a multiple of 3) from `data`.
pub(super) fn decode_index_buffer(data: &[u8], count: usize) -> Result<Vec<u32>, String> {
    if count % 3 != 0 {
        return Err(format!("{count} triangle indices, not a multiple of 3"));
    }
    let tris = count / 3;
    if data.len() < 1 + tris + 16 {
        return Err("index stream shorter than its codes and table".into());
    }
    if data[0] & 0xf0 != INDEX_HEADER {
        return Err(format!("index stream header {:#04x}, not meshoptimizer's", data[0]));
    }
    let version = data[0] & 0x0f;
    if version > 1 {
        return Err(format!("index codec version {version}"));
    }
    let fecmax = if version >= 1 { 13 } else { 15 };
    let codes = &data[1..1 + tris];
    let safe_end = data.len() - 16;
    let table = &data[safe_end..];
    let mut pos = 1 + tris;
    let mut edges = [[u32::MAX; 2]; 16];
    let mut verts = [u32::MAX; 16];
    let (mut eo, mut vo) = (0usize, 0usize);
    let (mut next, mut last) = (0u32, 0u32);
    let mut out = Vec::with_capacity(count);
    let push_v = |verts: &mut [u32; 16], vo: &mut usize, v: u32, cond: bool| {
        verts[*vo] = v;
        *vo = (*vo + cond as usize) & 15;
    };
    let push_e = |edges: &mut [[u32; 2]; 16], eo: &mut usize, a: u32, b: u32| {
        edges[*eo] = [a, b];
        *eo = (*eo + 1) & 15;
    };
    // A free index: a zigzag varint delta from the last one (the stream's safe end bounds it).
    let index = |pos: &mut usize, last: u32| -> Result<u32, String> {
        let mut v = 0u32;
        for i in 0..5 {
            let b = *data.get(*pos).filter(|_| *pos < safe_end).ok_or("index stream ends in an index")?;
            *pos += 1;
            v |= ((b & 127) as u32) << (7 * i);
            if b < 128 {
                break;
            }
        }
        Ok(last.wrapping_add((v >> 1) ^ 0u32.wrapping_sub(v & 1)))
    };
    let vfifo = |verts: &[u32; 16], vo: usize, back: usize| verts[(vo.wrapping_sub(back)) & 15];
    for &code in codes {
        if pos > safe_end {
            return Err("index stream ends inside its triangles".into());
        }
        if code < 0xf0 {
            let fe = (code >> 4) as usize;
            let [a, b] = edges[(eo.wrapping_sub(1 + fe)) & 15];
            let fec = (code & 15) as usize;
            let c = if fec < fecmax {
                let c = if fec == 0 { next } else { vfifo(&verts, vo, 1 + fec) };
                if fec == 0 {
                    next = next.wrapping_add(1);
                }
                push_v(&mut verts, &mut vo, c, fec == 0);
                c
            } else {
                let c = if fec != 15 {
                    // 13 and 14: the last free index ∓ 1.
                    if fec == 13 { last.wrapping_sub(1) } else { last.wrapping_add(1) }
                } else {
                    index(&mut pos, last)?
                };
                last = c;
                push_v(&mut verts, &mut vo, c, true);
                c
            };
            out.extend_from_slice(&[a, b, c]);
            push_e(&mut edges, &mut eo, c, b);
            push_e(&mut edges, &mut eo, a, c);
        } else {
            let (a, b, c, feb, fec);
            if code < 0xfe {
                let aux = table[(code & 15) as usize];
                feb = (aux >> 4) as usize;
                fec = (aux & 15) as usize;
                a = next;
                next = next.wrapping_add(1);
                b = if feb == 0 { next } else { vfifo(&verts, vo, feb) };
                if feb == 0 {
                    next = next.wrapping_add(1);
                }
                c = if fec == 0 { next } else { vfifo(&verts, vo, fec) };
                if fec == 0 {
                    next = next.wrapping_add(1);
                }
            } else {
                let aux = *data.get(pos).filter(|_| pos < safe_end).ok_or("index stream ends in a code")?;
                pos += 1;
                let fea_free = code == 0xff;
                feb = (aux >> 4) as usize;
                fec = (aux & 15) as usize;
                if aux == 0 {
                    next = 0;
                }
                // `next` counts up for each new vertex in order a, b, c, before any free index.
                let mut take = || {
                    next = next.wrapping_add(1);
                    next.wrapping_sub(1)
                };
                let mut a0 = if fea_free { 0 } else { take() };
                let mut b0 = if feb == 0 { take() } else { vfifo(&verts, vo, feb) };
                let mut c0 = if fec == 0 { take() } else { vfifo(&verts, vo, fec) };
                if fea_free {
                    a0 = index(&mut pos, last)?;
                    last = a0;
                }
                if feb == 15 {
                    b0 = index(&mut pos, last)?;
                    last = b0;
                }
                if fec == 15 {
                    c0 = index(&mut pos, last)?;
                    last = c0;
                }
                (a, b, c) = (a0, b0, c0);
            }
            out.extend_from_slice(&[a, b, c]);
            push_v(&mut verts, &mut vo, a, true);
            push_v(&mut verts, &mut vo, b, feb == 0 || feb == 15);
            push_v(&mut verts, &mut vo, c, fec == 0 || fec == 15);
            push_e(&mut edges, &mut eo, b, a);
            push_e(&mut edges, &mut eo, c, b);
            push_e(&mut edges, &mut eo, a, c);
        }
    }
    if pos != safe_end {
        return Err(format!("index stream has {} bytes over before its table", safe_end as isize - pos as isize));
    }
    Ok(out)
}

/// The exponential filter in place: each 4-byte value is a 24-bit signed mantissa (low bits)
/// times 2 to an 8-bit signed exponent (high byte), written back as an f32.
pub(super) fn exponential_filter(data: &mut [u8]) {
    for c in data.chunks_exact_mut(4) {
        let v = i32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        let e = v >> 24;
        let m = (v << 8) >> 8;
        let f = m as f64 * 2f64.powi(e);
        c.copy_from_slice(&(f as f32).to_le_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exponential_filter_values() {
        let enc = |m: i32, e: i32| ((e << 24) | (m & 0xff_ffff)).to_le_bytes();
        let mut d: Vec<u8> = [enc(3, -1), enc(-5, 2), enc(0x7f_ffff, -23), enc(1, 0)].concat();
        exponential_filter(&mut d);
        let f: Vec<f32> = d.chunks(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        assert_eq!(f, vec![1.5, -20.0, 0x7f_ffff as f32 / 8_388_608.0, 1.0]);
    }

    #[test]
    fn malformed_streams_are_errors_not_panics() {
        assert!(decode_vertex_buffer(&[], 4, 12).is_err());
        assert!(decode_vertex_buffer(&[0xa0; 8], 4, 12).is_err());
        assert!(decode_vertex_buffer(&[0xb0; 64], 4, 12).is_err());
        assert!(decode_vertex_buffer(&[0xa0; 64], 4, 10).is_err());
        assert!(decode_index_buffer(&[0xe1; 10], 6).is_err());
        assert!(decode_index_buffer(&[0xe1; 40], 7).is_err());
        // Every prefix and every byte value at every position of small streams: no panic.
        let mut s = vec![0xa0u8];
        s.extend(std::iter::repeat_n(0x55u8, 80));
        for n in 0..s.len() {
            let _ = decode_vertex_buffer(&s[..n], 20, 8);
        }
        let mut t = vec![0xe1u8];
        t.extend((0..40u8).map(|i| i.wrapping_mul(37)));
        for i in 0..t.len() {
            for v in [0u8, 0x0f, 0xf0, 0xfd, 0xfe, 0xff] {
                let mut u = t.clone();
                u[i] = v;
                let _ = decode_index_buffer(&u, 9);
                let _ = decode_vertex_buffer(&u, 7, 4);
            }
        }
    }
}
