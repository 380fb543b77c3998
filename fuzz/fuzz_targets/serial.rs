//! The serial decoder (`motor_protocol::FrameDecoder`) on bytes as a serial port might deliver
//! them. The input's first byte picks the chunk size; the rest goes on the wire twice: as it is
//! (garbage, mostly), then as the body of a frame with the right CRC and COBS, so that the
//! header and payload parsers see arbitrary content behind a valid frame. Nothing may panic;
//! the decoder's buffer stays within its capacity; every frame it accepts encodes again and
//! decodes back to the same message.
#![no_main]

use libfuzzer_sys::fuzz_target;
use motor_protocol::{
    DELIMITER, FRAME_CRC, FrameDecoder, INPUT_CAPACITY_BYTES, decode_frame, encode,
};

/// `body` as a frame on the wire: delimiter, COBS(body ‖ CRC-32 little-endian), delimiter.
fn framed(body: &[u8]) -> Vec<u8> {
    let mut raw = body.to_vec();
    raw.extend_from_slice(&FRAME_CRC.checksum(body).to_le_bytes());
    let mut wire = vec![DELIMITER];
    wire.extend(cobs::encode_vec(&raw));
    wire.push(DELIMITER);
    wire
}

fuzz_target!(|input: &[u8]| {
    let Some((&chunk, body)) = input.split_first() else {
        return;
    };
    let chunk = usize::from(chunk).max(1);
    let mut stream = body.to_vec();
    stream.extend(framed(body));
    let mut decoder = FrameDecoder::new();
    let mut frame = Vec::new();
    for piece in stream.chunks(chunk) {
        decoder.push(piece);
        assert!(decoder.buffered_bytes() <= INPUT_CAPACITY_BYTES);
        while let Some(decoded) = decoder.next_frame() {
            let Ok(message) = decoded else { continue };
            frame.clear();
            encode(&message, &mut frame).expect("an accepted message encodes");
            let again = decode_frame(&frame[1..frame.len() - 1]).expect("its own frame decodes");
            assert_eq!(again, message);
        }
    }
});
