//! `gphoto2-camera-host`: the child process that owns libgphoto2 (started
//! by the gphoto2 camera backend; speaks JSON lines on stdin/stdout).

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    camera_gphoto2::host::serve_stdio()?;
    Ok(())
}
