//! A frame's depth on the wire: `RgbdFrame.depth_u16le` holds the depth image's `u16` values
//! as little-endian byte pairs, row-major.

use prost::bytes::Bytes;
use std::borrow::Cow;

/// The depth values as the wire carries them.
pub fn depth_bytes(depth: &[u16]) -> Bytes {
    let pairs: Vec<[u8; 2]> = depth.iter().map(|d| d.to_le_bytes()).collect();
    pairs.into_flattened().into()
}

/// The wire's bytes of depth that `native` holds as `u16`s in the host's byte order (a camera
/// SDK's Z16 buffer): `native` itself on a little-endian host, each pair swapped otherwise.
pub fn depth_bytes_from_native(mut native: Vec<u8>) -> Bytes {
    if cfg!(target_endian = "big") {
        native.chunks_exact_mut(2).for_each(|pair| pair.swap(0, 1));
    }
    native.into()
}

/// The depth values of the wire's bytes; a trailing odd byte is ignored (callers that must
/// refuse it check the length first).
pub fn depth_values(bytes: &[u8]) -> Vec<u16> {
    let (pairs, _odd) = bytes.as_chunks::<2>();
    pairs.iter().map(|&pair| u16::from_le_bytes(pair)).collect()
}

/// [`depth_values`] without a copy where it can be: on a little-endian host, bytes that start
/// on a `u16` boundary already are the values (a frame decoded in place in shared memory).
pub fn depth_view(bytes: &[u8]) -> Cow<'_, [u16]> {
    let pairs = &bytes[..bytes.len() & !1];
    match bytemuck::try_cast_slice(pairs) {
        Ok(values) if cfg!(target_endian = "little") => Cow::Borrowed(values),
        _ => Cow::Owned(depth_values(bytes)),
    }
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
        assert_eq!(&*depth_view(&bytes), &depth);
    }

    #[test]
    fn native_depth_becomes_the_wire_form() {
        let depth = [0u16, 1, 258, 65535];
        let native: Vec<u8> = depth.iter().flat_map(|d| d.to_ne_bytes()).collect();
        assert_eq!(depth_bytes_from_native(native), depth_bytes(&depth));
    }

    #[test]
    fn a_view_is_the_values_on_a_u16_boundary_and_a_copy_off_it() {
        let depth = [7u16, 300, 65000];
        // A trailing odd byte is ignored either way.
        let mut on_boundary = depth_bytes(&depth).to_vec();
        on_boundary.push(9);
        let mut off_boundary = vec![0u8];
        off_boundary.extend_from_slice(&on_boundary);
        let (view, copy) = (depth_view(&on_boundary), depth_view(&off_boundary[1..]));
        assert_eq!((&*view, &*copy), (&depth[..], &depth[..]));
        assert!(matches!(copy, Cow::Owned(_)));
        if cfg!(target_endian = "little") {
            assert!(matches!(view, Cow::Borrowed(_)));
        }
    }
}
