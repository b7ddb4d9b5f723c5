//! The binary embeds libpython through trajevo-python, whose build script reports the folder of the
//! libpython it was built against (`links` metadata). Put it on the rpath of every target of this package
//! (binary, tests, benches), so they find that interpreter (not the system's) without LD_LIBRARY_PATH.
fn main() {
    if let Ok(dir) = std::env::var("DEP_TRAJEVO_PYTHON_LIBDIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
