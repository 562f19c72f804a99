//! The EDS parser on arbitrary bytes: it never panics, and what it accepts it accepts again
//! with the same result.
#![no_main]

use libfuzzer_sys::fuzz_target;
use scarad_drivers::canopen::eds::Eds;

fuzz_target!(|input: &[u8]| {
    if let Ok(eds) = Eds::parse_bytes(input) {
        assert_eq!(Eds::parse_bytes(input).as_ref(), Ok(&eds));
        for object in eds.objects() {
            assert!(!object.entries.is_empty(), "object {:#06x} without a value", object.index);
        }
    }
});
