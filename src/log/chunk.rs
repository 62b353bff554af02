//! Decompression and CRC check of one MCAP chunk, into a buffer reused across chunks.
//!
//! The `mcap` crate's sans-io reader does the same job, but per chunk it allocates fresh
//! buffers (page faults on every chunk), copies the compressed bytes once more, and lets lz4
//! verify its own XXH32 block and content checksums, which cost a third of the decode time on
//! pitwall's own logs. Those checksums cover the same bytes as the MCAP chunk CRC-32 that
//! is checked here anyway, so they are skipped when (and only when) the chunk has a CRC.
//! Together this is what brings the reader to the 2 million messages per second per core of
//! the ingest target.

use std::ptr;

use lz4::liblz4::{
    LZ4F_VERSION, LZ4F_createDecompressionContext, LZ4F_decompress, LZ4F_freeDecompressionContext,
    LZ4F_resetDecompressionContext, LZ4FDecompressOptions, LZ4FDecompressionContext, check_error,
};

/// Owns an lz4 frame decompression context.
struct Lz4Context(LZ4FDecompressionContext);

impl Drop for Lz4Context {
    fn drop(&mut self) {
        // SAFETY: the context was created by LZ4F_createDecompressionContext and is freed once.
        unsafe { LZ4F_freeDecompressionContext(self.0) };
    }
}

/// Reusable state for decompressing chunks.
#[derive(Default)]
pub(super) struct ChunkDecoder {
    out: Vec<u8>,
    lz4: Option<Lz4Context>,
    zstd: Option<zstd::bulk::Decompressor<'static>>,
}

impl ChunkDecoder {
    /// The uncompressed records of a chunk, checked against `size` and, unless `crc` is 0
    /// (MCAP: no CRC written), against the CRC-32 of the uncompressed bytes.
    pub(super) fn decode<'a>(
        &'a mut self,
        compression: &str,
        data: &'a [u8],
        size: usize,
        crc: u32,
    ) -> Result<&'a [u8], String> {
        let out: &[u8] = match compression {
            "" => data,
            "lz4" => {
                self.lz4_frames(data, size, crc != 0)?;
                &self.out[..size]
            }
            "zstd" => {
                let z = match &mut self.zstd {
                    Some(z) => z,
                    None => self.zstd.insert(
                        zstd::bulk::Decompressor::new()
                            .map_err(|e| format!("zstd decoder could not start: {e}"))?,
                    ),
                };
                self.out.clear();
                self.out.reserve(size);
                let n = z
                    .decompress_to_buffer(data, &mut self.out)
                    .map_err(|e| format!("zstd: {e} (declared size {size} bytes)"))?;
                &self.out[..n]
            }
            other => {
                return Err(format!(
                    "compression `{other}` is not supported (pitwall reads lz4, zstd and none)"
                ));
            }
        };
        if out.len() != size {
            return Err(format!(
                "it decompresses to {} bytes, its header declares {size}",
                out.len()
            ));
        }
        if crc != 0 {
            let got = crc32fast::hash(out);
            if got != crc {
                return Err(format!(
                    "CRC-32 of the content is {got:08x}, the header declares {crc:08x}"
                ));
            }
        }
        Ok(out)
    }

    /// Decodes the lz4 frame(s) in `src` into `self.out[..size]`.
    fn lz4_frames(&mut self, src: &[u8], size: usize, skip_checksums: bool) -> Result<(), String> {
        if self.lz4.is_none() {
            let mut ctx = LZ4FDecompressionContext(ptr::null_mut());
            // SAFETY: writes a fresh context into `ctx`, owned from here by `Lz4Context`.
            check_error(unsafe { LZ4F_createDecompressionContext(&mut ctx, LZ4F_VERSION) })
                .map_err(|e| format!("lz4 decoder could not start: {e}"))?;
            self.lz4 = Some(Lz4Context(ctx));
        }
        let ctx = self.lz4.as_ref().expect("created above").0;
        if self.out.len() < size {
            self.out.resize(size, 0);
        }
        // `stable_dst`: the whole frame is decoded into one buffer, so earlier output stays
        // in place; `reserved[0]` is lz4 1.10's `skipChecksums`.
        let options = LZ4FDecompressOptions {
            stable_dst: 1,
            reserved: [u32::from(skip_checksums), 0, 0],
        };
        let (mut read, mut wrote, mut hint) = (0usize, 0usize, 1usize);
        let result = loop {
            if read == src.len() {
                break if hint == 0 {
                    Ok(())
                } else {
                    Err("the lz4 frame ends early".to_string())
                };
            }
            let mut dst_len = size - wrote;
            let mut src_len = src.len() - read;
            // SAFETY: both ranges lie inside live buffers (`src[read..]`, `out[wrote..size]`)
            // that do not overlap; lz4 writes at most `dst_len` and reads at most `src_len`.
            let code = unsafe {
                LZ4F_decompress(
                    ctx,
                    self.out.as_mut_ptr().add(wrote),
                    &mut dst_len,
                    src.as_ptr().add(read),
                    &mut src_len,
                    &options,
                )
            };
            match check_error(code) {
                Ok(h) => hint = h,
                Err(e) => break Err(format!("lz4: {e}")),
            }
            if src_len == 0 && dst_len == 0 {
                break Err(format!(
                    "lz4 output exceeds the declared size of {size} bytes"
                ));
            }
            read += src_len;
            wrote += dst_len;
        };
        if result.is_err() {
            // SAFETY: a valid context; resetting makes it usable for the next chunk.
            unsafe { LZ4F_resetDecompressionContext(ctx) };
        }
        result?;
        if wrote != size {
            return Err(format!(
                "it decompresses to {wrote} bytes, its header declares {size}"
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn lz4_frame(data: &[u8]) -> Vec<u8> {
        let mut enc = lz4::EncoderBuilder::new().build(Vec::new()).unwrap();
        enc.write_all(data).unwrap();
        let (v, r) = enc.finish();
        r.unwrap();
        v
    }

    fn sample() -> Vec<u8> {
        (0..300_000u32)
            .flat_map(|i| (i % 251).to_le_bytes())
            .collect()
    }

    #[test]
    fn lz4_zstd_and_none_round_trip_and_check_the_crc() {
        let raw = sample();
        let crc = crc32fast::hash(&raw);
        let mut d = ChunkDecoder::default();
        let lz = lz4_frame(&raw);
        assert_eq!(d.decode("lz4", &lz, raw.len(), crc).unwrap(), &raw[..]);
        // Reused buffers: a second, shorter chunk decodes to exactly its own bytes.
        let short = &raw[..1000];
        let lz2 = lz4_frame(short);
        let crc2 = crc32fast::hash(short);
        assert_eq!(d.decode("lz4", &lz2, 1000, crc2).unwrap(), short);
        let zs = zstd::bulk::compress(&raw, 3).unwrap();
        assert_eq!(d.decode("zstd", &zs, raw.len(), crc).unwrap(), &raw[..]);
        assert_eq!(d.decode("", &raw, raw.len(), crc).unwrap(), &raw[..]);
        // Without a CRC (0) the content is taken as is.
        assert_eq!(d.decode("lz4", &lz, raw.len(), 0).unwrap(), &raw[..]);
    }

    #[test]
    fn corruption_size_and_crc_mismatches_are_errors_and_the_decoder_recovers() {
        let raw = sample();
        let crc = crc32fast::hash(&raw);
        let mut d = ChunkDecoder::default();
        let lz = lz4_frame(&raw);
        let e = d.decode("lz4", &lz, raw.len(), crc ^ 1).unwrap_err();
        assert!(e.contains("CRC-32"), "{e}");
        let e = d.decode("lz4", &lz, raw.len() - 1, crc).unwrap_err();
        assert!(e.contains("exceeds") || e.contains("declares"), "{e}");
        let e = d.decode("lz4", &lz, raw.len() + 8, crc).unwrap_err();
        assert!(e.contains("declares"), "{e}");
        let e = d
            .decode("lz4", &lz[..lz.len() / 2], raw.len(), crc)
            .unwrap_err();
        assert!(e.contains("ends early"), "{e}");
        let mut flipped = lz.clone();
        flipped[lz.len() / 2] ^= 0x55;
        assert!(d.decode("lz4", &flipped, raw.len(), crc).is_err());
        let e = d.decode("brotli", &lz, raw.len(), crc).unwrap_err();
        assert!(e.contains("brotli"), "{e}");
        let e = d.decode("", &raw[1..], raw.len(), crc).unwrap_err();
        assert!(e.contains("declares"), "{e}");
        // After all of that, a good chunk still decodes.
        assert_eq!(d.decode("lz4", &lz, raw.len(), crc).unwrap(), &raw[..]);
    }
}
