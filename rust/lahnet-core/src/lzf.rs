//! LZF (liblzf) decompression, as PCD's `binary_compressed` stores its data.
//!
//! The output size comes from the file, so it is input: it is capped before anything is
//! allocated, and decompression stops at the first byte beyond it instead of growing.

use crate::error::{invalid, Result};

/// Largest decompressed size accepted (PCD clouds of ~100 M points of 16 bytes).
pub const MAX_OUTPUT: usize = 1 << 31;

/// Decompresses `src` into exactly `size` bytes; any other outcome is an error.
pub fn decompress(src: &[u8], size: usize) -> Result<Vec<u8>> {
    if size > MAX_OUTPUT {
        return invalid(format!(
            "LZF output of {size} bytes exceeds the limit of {MAX_OUTPUT}"
        ));
    }
    // Every control byte yields at most 264 output bytes: a size beyond that bound is a lie
    // of the header, refused before any work.
    if size > src.len().saturating_mul(264) {
        return invalid(format!(
            "LZF data of {} bytes cannot expand to {size} bytes",
            src.len()
        ));
    }
    let mut out = Vec::with_capacity(size);
    let mut i = 0;
    while i < src.len() {
        let ctrl = src[i] as usize;
        i += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            if i + run > src.len() {
                return invalid("truncated LZF literal");
            }
            if out.len() + run > size {
                return invalid(format!("LZF data expands beyond {size} bytes"));
            }
            out.extend_from_slice(&src[i..i + run]);
            i += run;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                let Some(&extra) = src.get(i) else {
                    return invalid("truncated LZF reference");
                };
                len += extra as usize;
                i += 1;
            }
            let Some(&low) = src.get(i) else {
                return invalid("truncated LZF reference");
            };
            i += 1;
            let back = ((ctrl & 0x1f) << 8) + low as usize + 1;
            if back > out.len() {
                return invalid("LZF reference before the start of the output");
            }
            let len = len + 2;
            if out.len() + len > size {
                return invalid(format!("LZF data expands beyond {size} bytes"));
            }
            let start = out.len() - back;
            for k in 0..len {
                // A reference may overlap the bytes it produces (run-length style).
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != size {
        return invalid(format!(
            "LZF data decompressed to {} bytes, expected {size}",
            out.len()
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A plain literal-only encoder: enough to round-trip arbitrary data.
    fn literals(data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        for chunk in data.chunks(32) {
            out.push((chunk.len() - 1) as u8);
            out.extend_from_slice(chunk);
        }
        out
    }

    #[test]
    fn back_reference_overlapping_its_output() {
        // "ab" then a reference of length 6 at distance 2: "abababab".
        let src = [1, b'a', b'b', 4 << 5, 1];
        assert_eq!(decompress(&src, 8).unwrap(), b"abababab");
    }

    #[test]
    fn lying_sizes_fail_without_work() {
        assert!(decompress(&[0, 1], 1 << 40).is_err());
        assert!(decompress(&[0, 1], 1000).is_err());
        assert!(decompress(&[0, 1], 0).is_err());
        assert!(decompress(&[1 << 5, 0], 3).is_err()); // reference with no output
    }

    proptest! {
        #[test]
        fn literal_round_trip(data in proptest::collection::vec(any::<u8>(), 0..2000)) {
            prop_assert_eq!(decompress(&literals(&data), data.len()).unwrap(), data);
        }

        #[test]
        fn arbitrary_bytes_never_panic(
            src in proptest::collection::vec(any::<u8>(), 0..512), size in 0usize..200_000
        ) {
            if let Ok(out) = decompress(&src, size) {
                prop_assert_eq!(out.len(), size);
            }
        }
    }
}
