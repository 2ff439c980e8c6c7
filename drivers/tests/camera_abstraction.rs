//! The transport-agnostic camera types: pool, frames, pixel formats, features.

use lightstage_drivers::camera::{BufferPool, Feature, Frame, FrameStatus, PixelFormat};

#[test]
fn pool_hands_out_preallocated_buffers_and_never_grows() {
    let mut pool = BufferPool::new(2, 64);
    let a = pool.take().unwrap();
    let a_ptr = a.as_ptr();
    let b = pool.take().unwrap();
    assert!(pool.take().is_none(), "a third buffer would be an underrun");
    pool.give_back(a);
    // The same allocation comes back.
    let again = pool.take().unwrap();
    assert_eq!(again.as_ptr(), a_ptr);
    pool.give_back(again);
    pool.give_back(b);
    // A foreign buffer (wrong size) or an extra one is not admitted.
    pool.give_back(vec![0; 10]);
    pool.give_back(vec![0; 64]);
    assert_eq!(pool.free_count(), 2);
    assert_eq!((pool.count(), pool.buffer_len()), (2, 64));
}

#[test]
fn frame_exposes_payload_and_image_within_bounds() {
    let mut f = Frame::new(vec![0; 16]);
    f.buffer_mut()[..4].copy_from_slice(&[1, 2, 3, 4]);
    f.payload_len = 6;
    f.image_len = 4;
    assert_eq!(f.image(), &[1, 2, 3, 4]);
    assert_eq!(f.payload().len(), 6);
    // Lengths beyond the buffer are clamped, never a panic.
    f.payload_len = 100;
    f.image_len = 50;
    assert_eq!(f.payload().len(), 16);
    assert_eq!(f.image().len(), 16);
    assert_eq!(f.into_buffer().len(), 16);
}

#[test]
fn pixel_format_sizes_follow_pfnc_bits() {
    assert_eq!(PixelFormat::BAYER_RG8.bits_per_pixel(), 8);
    assert_eq!(PixelFormat::MONO16.bits_per_pixel(), 16);
    // The dome's cameras: 2668 x 4096 BayerRG8.
    assert_eq!(PixelFormat::BAYER_RG8.image_len(2668, 4096), 2668 * 4096);
    assert_eq!(PixelFormat(0x010C_0006).image_len(3, 1), 5); // 12-bit packed rounds up
    assert_eq!(PixelFormat::BAYER_RG8.name(), Some("BayerRG8"));
}

#[test]
fn feature_names_are_sfnc_and_round_trip() {
    for f in Feature::ALL {
        assert_eq!(Feature::from_name(f.name()), Some(f));
    }
    assert_eq!(Feature::ExposureTime.to_string(), "ExposureTime");
    assert_eq!(Feature::from_name("exposuretime"), None);
    assert!(FrameStatus::Complete.is_complete());
    assert!(!FrameStatus::Interrupted.is_complete());
}
