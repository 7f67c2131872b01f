//! The lab's `rtg-demo`, built by the test package so that its tests get it
//! as `CARGO_BIN_EXE_rtg-testbed`, rebuilt before they run: the tests start
//! the services as its subcommands (`rtg-testbed plant-sim serve ...`,
//! `rtg-testbed controller ...`), the same code as the services' binaries.

fn main() -> anyhow::Result<()> {
    lab::demo::main()
}
