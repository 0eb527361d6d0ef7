//! The config files: a training config (`TrainConfig::parse`, what `hippo train --config` reads) and the
//! replay server's settings file (`net::settings::layered`, the same layering every service binary
//! uses), both from the input as TOML text; lines after a line `#--set` are `--set key=value`
//! overrides. Checks: parsing answers with a result, never a panic; an accepted training config is
//! written back as TOML that parses to the same config, and its overrides give a valid config or an
//! error.
#![no_main]

use std::path::PathBuf;
use std::sync::LazyLock;

use learner::config::TrainConfig;
use libfuzzer_sys::fuzz_target;
use replay::server::ReplayConfig;

static DIR: LazyLock<PathBuf> = LazyLock::new(|| hippo_fuzz::scratch("config"));

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let (file, sets) = text.split_once("\n#--set\n").unwrap_or((text, ""));
    if let Ok(config) = TrainConfig::parse(file) {
        let written = toml::to_string(&config).expect("an accepted config serialises");
        let again = TrainConfig::parse(&written).expect("a written config parses");
        assert!(again == config, "a written config reads back the same:\n{written}");
        let overrides: Vec<String> = sets.lines().map(str::to_owned).collect();
        if let Ok(changed) = config.with_overrides(&overrides) {
            changed.validate().expect("overrides give a valid config");
        }
    }
    let path = DIR.join("replay.toml");
    std::fs::write(&path, file).expect("writing the settings file");
    let no_flags = toml::Table::new();
    if let Ok(mut settings) = net::settings::layered::<ReplayConfig>(Some(&path), &no_flags) {
        // Named files are read by validate: keep the fuzzer to this file.
        settings.tls_cert = None;
        settings.tls_key = None;
        let _ = settings.validate();
    }
});
