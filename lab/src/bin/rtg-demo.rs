//! `rtg-demo`: the distributed loop in one command (see `lab::demo`).

fn main() -> anyhow::Result<()> {
    lab::demo::main()
}
