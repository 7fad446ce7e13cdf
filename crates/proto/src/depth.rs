//! A frame's depth on the wire: `RgbdFrame.depth_u16le` holds the depth image's `u16` values
//! as little-endian byte pairs, row-major.

use prost::bytes::Bytes;

/// The depth values as the wire carries them.
pub fn depth_bytes(depth: &[u16]) -> Bytes {
    depth
        .iter()
        .flat_map(|d| d.to_le_bytes())
        .collect::<Vec<u8>>()
        .into()
}

/// The depth values of the wire's bytes; a trailing odd byte is ignored (callers that must
/// refuse it check the length first).
pub fn depth_values(bytes: &[u8]) -> Vec<u16> {
    bytes
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_goes_through_the_wire_unchanged_and_little_endian() {
        let depth = [0u16, 1, 258, 65535];
        let bytes = depth_bytes(&depth);
        assert_eq!(&bytes[..], &[0, 0, 1, 0, 2, 1, 255, 255]);
        assert_eq!(depth_values(&bytes), depth);
    }
}
