//! Records the git commit the `swarmpilot` binary is built from, and
//! whether the work tree had uncommitted changes, for every run's
//! provenance (`trainer::provenance`): `VERGEN_GIT_SHA` and
//! `VERGEN_GIT_DIRTY` (`VERGEN_IDEMPOTENT_OUTPUT` outside a git checkout).

use vergen_gitcl::{Emitter, GitclBuilder};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let git = GitclBuilder::default().sha(false).dirty(true).build()?;
    Emitter::default().add_instructions(&git)?.emit()?;
    // The dirty flag must follow the sources the binary is built from, not
    // only the commits: rerun when any of them changes.
    for dir in [
        "src",
        "../sim/src",
        "../runtime/src",
        "../llm/src",
        "../render/src",
        "../scenarios",
    ] {
        println!("cargo:rerun-if-changed={dir}");
    }
    Ok(())
}
