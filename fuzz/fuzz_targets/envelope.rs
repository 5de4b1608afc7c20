//! The message decoder (`vap_protocol::decode`), and what a receiver does next
//! with what it accepted: re-encoding (the link forwards bytes, the recorder
//! re-encodes), the teleprogram's validation and signature check (the rover),
//! its file form (the Earth station writes `teleprogram.toml`).
#![no_main]

use libfuzzer_sys::fuzz_target;
use vap_protocol::{Message, MessageKind, decode, decode_expect, encode, peek_header};

fuzz_target!(|bytes: &[u8]| {
    let _ = peek_header(bytes);
    let _ = decode_expect(bytes, &[MessageKind::TeleprogramUpload, MessageKind::TransportAck]);
    let Ok(env) = decode(bytes) else { return };
    // What decodes encodes again, and that decodes.
    let again = encode(&env).expect("a decoded envelope encodes");
    decode(&again).expect("a re-encoded envelope decodes");
    if let Message::TeleprogramUpload { program, sequence, signature } = &env.body {
        let key = vap_protocol::signing::OperatorKey::from_secret_bytes([7; 32]).public();
        let mut gate = vap_protocol::signing::UploadGate::new(key);
        let _ = gate.admit(program, *sequence, signature);
        if program.validate().is_ok() {
            if let Some(n) = &program.network {
                let _ = n.wire_bytes();
                for r in &n.routes {
                    let _ = r.length_m();
                }
            }
            // A valid program written in its file form reads back as itself.
            let text = program.to_toml_string();
            let back = vap_protocol::Teleprogram::from_toml_str(&text).expect("a valid program's file reads back");
            assert_eq!(&back, program, "the file form of a valid program round-trips");
        }
    }
});
