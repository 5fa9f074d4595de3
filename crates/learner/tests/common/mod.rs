//! Shared by the learner's test files.

/// libtorch's generator is global and the tests of one file run in parallel threads: a test
/// that seeds it holds this lock over the seed and the draws it needs repeatable, and so does
/// every test whose draws could fall between them.
pub fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}
