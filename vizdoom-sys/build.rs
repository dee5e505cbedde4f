//! Compiles the C++ shim against a ViZDoom 1.3.2 tree built by `make setup`, links
//! libvizdoom statically, builds the engine guard, and bakes in the runtime directory.
use std::env;
use std::path::{Path, PathBuf};

fn main() {
    let manifest = PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap());
    let root = manifest.parent().unwrap().to_path_buf();
    println!("cargo:rerun-if-env-changed=VIZDOOM_SRC_DIR");
    println!("cargo:rerun-if-env-changed=VIZDOOM_RUNTIME_DIR");
    println!("cargo:rerun-if-changed=shim/vzd_shim.cpp");
    println!("cargo:rerun-if-changed=shim/vzd_shim.h");
    println!("cargo:rerun-if-changed=shim/guard.c");

    let src = env::var_os("VIZDOOM_SRC_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join(".deps/vizdoom-1.3.2"));
    let lib = src.join("build/bin/libvizdoom.a");
    if !lib.exists() {
        panic!(
            "libvizdoom not found at {}: run `make setup` first (or set VIZDOOM_SRC_DIR \
             to a built ViZDoom 1.3.2 source tree)",
            lib.display()
        );
    }
    println!("cargo:rerun-if-changed={}", lib.display());

    cc::Build::new()
        .cpp(true)
        .std("c++14")
        .file("shim/vzd_shim.cpp")
        .include(src.join("include"))
        .include("shim")
        .flag_if_supported("-Wno-unused-parameter")
        .compile("vzd_shim");

    println!(
        "cargo:rustc-link-search=native={}",
        lib.parent().unwrap().display()
    );
    println!("cargo:rustc-link-lib=static=vizdoom");
    for boost in [
        "boost_filesystem",
        "boost_thread",
        "boost_system",
        "boost_chrono",
        "boost_date_time",
        "boost_regex",
        "boost_iostreams",
    ] {
        println!("cargo:rustc-link-lib=dylib={boost}");
    }
    for sys in ["pthread", "rt", "stdc++"] {
        println!("cargo:rustc-link-lib=dylib={sys}");
    }

    let out = PathBuf::from(env::var("OUT_DIR").unwrap());
    let guard = out.join("vizdoom-guard");
    build_guard(&manifest.join("shim/guard.c"), &guard);
    println!("cargo:rustc-env=VZD_GUARD_PATH={}", guard.display());

    let runtime = env::var_os("VIZDOOM_RUNTIME_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join(".deps/vizdoom"));
    println!(
        "cargo:rustc-env=VZD_DEFAULT_RUNTIME_DIR={}",
        runtime.display()
    );
}

fn build_guard(source: &Path, exe: &Path) {
    let compiler = cc::Build::new().get_compiler();
    let status = compiler
        .to_command()
        .arg("-O2")
        .arg("-o")
        .arg(exe)
        .arg(source)
        .status()
        .expect("running the C compiler for the engine guard");
    assert!(status.success(), "building the engine guard failed");
}
