//! Shared build script for every package whose binaries or tests link libmujoco.
//! mujoco-rs sets no rpath, so without this a binary fails with "cannot open shared object file".
//! `$ORIGIN` finds the library beside the binary (Docker image); the second entry finds
//! `third_party/mujoco/lib` in a checkout.

#![allow(clippy::print_stdout)]

fn main() {
    println!("cargo:rustc-link-arg=-Wl,-rpath,$ORIGIN");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
}
