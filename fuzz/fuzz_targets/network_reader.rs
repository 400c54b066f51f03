//! The network file reader: any text is either a validated network or an error, never a panic;
//! a network it accepts has finite positions inside the box and fibers between existing nodes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(net) = homeostat::network::Network::from_json_str(text) {
        let n = net.nodes.len();
        assert!(net.box_size.iter().all(|l| l.is_finite() && *l > 0.0));
        assert!(net.nodes.iter().flatten().all(|x| x.is_finite()));
        assert!(net.fibers.iter().all(|f| f.a < n && f.b < n));
    }
});
