//! Finds the Python that pyo3 builds against (PYO3_PYTHON, normally the project's .venv), records its
//! site-packages and home for the worker, and puts the matching libpython on the rpath of this crate's
//! test binaries.
fn main() {
    pyo3_build_config::use_pyo3_cfgs();
    let config = pyo3_build_config::get();
    if let Some(dir) = config.lib_dir() {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        println!("cargo:libdir={dir}");
    }
    // The venv's site-packages (numpy) and the base installation's prefix (the stdlib): an embedded
    // interpreter finds neither by itself, it guesses its prefix from PATH.
    let ask = |code: &str| {
        config
            .executable()
            .and_then(|python| std::process::Command::new(python).args(["-c", code]).output().ok())
            .filter(|out| out.status.success())
            .map(|out| String::from_utf8_lossy(&out.stdout).trim().to_string())
            .unwrap_or_default()
    };
    let site = ask("import sysconfig; print(sysconfig.get_paths()['purelib'])");
    let home = ask("import sys; print(sys.base_prefix)");
    println!("cargo:rustc-env=TRAJEVO_BUILD_SITE_PACKAGES={site}");
    println!("cargo:rustc-env=TRAJEVO_BUILD_PYTHONHOME={home}");
    // The venv's interpreter itself: the Ray bridge (python/trajevo_ray_bridge.py) runs in it.
    let exe = config.executable().map(|e| e.to_string()).unwrap_or_default();
    println!("cargo:rustc-env=TRAJEVO_BUILD_PYTHON={exe}");
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    println!("cargo:rerun-if-changed=../../python/trajevo_runner.py");
}
