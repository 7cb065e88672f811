//! The TOML configuration with its validation: whatever validates builds an engine
//! configuration and converts its durations without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skycompass::config::Config;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cfg) = Config::from_toml_str(text, "fuzz.toml") {
        let engine = cfg
            .engine_config()
            .expect("a validated configuration builds");
        assert!(engine.solver.search_chi_step.is_finite());
        let _ = std::time::Duration::from_secs_f64(cfg.inputs.max_age_s);
        let _ = std::time::Duration::from_secs_f64(cfg.publish.stale_after_s);
        let _ = std::time::Duration::from_secs_f64(1.0 / cfg.source.replay.rate_hz);
        let _ = cfg.publish_config();
    }
});
