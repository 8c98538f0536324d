//! Recording streams, optionally cut at stage boundaries to time each stage.

use std::time::Instant;

use crate::error::Result;
use crate::gpu::{Gpu, Stream};

/// Wall milliseconds per stage, in first-seen order.
pub type StageTimes = Vec<(String, f64)>;

/// Records streams, optionally cutting them at stage boundaries to time each stage.
pub(crate) struct Recorder<'g> {
    pub(super) gpu: &'g Gpu,
    pub(super) stream: Option<Stream<'g>>,
    /// Per-stage wall milliseconds (submit and wait at every mark) when profiling.
    pub(super) profile: Option<Vec<(String, f64)>>,
    pub(super) since: Instant,
}

impl<'g> Recorder<'g> {
    pub fn new(gpu: &'g Gpu, profile: bool) -> Self {
        Recorder {
            gpu,
            stream: Some(Stream::new(gpu)),
            profile: profile.then(Vec::new),
            since: Instant::now(),
        }
    }

    pub fn s(&mut self) -> &mut Stream<'g> {
        self.stream.get_or_insert_with(|| Stream::new(self.gpu))
    }

    /// Ends stage `name`: when profiling, runs what was recorded and adds its time.
    pub fn mark(&mut self, name: &str) -> Result<()> {
        let Some(profile) = self.profile.as_mut() else {
            return Ok(());
        };
        if let Some(s) = self.stream.take() {
            s.submit_and_wait()?;
        }
        let ms = self.since.elapsed().as_secs_f64() * 1e3;
        match profile.iter_mut().find(|(n, _)| n == name) {
            Some(slot) => slot.1 += ms,
            None => profile.push((name.to_string(), ms)),
        }
        self.since = Instant::now();
        Ok(())
    }

    /// Submits what is left and waits (bounds memory: one chunk in flight).
    pub fn flush(&mut self) -> Result<()> {
        if let Some(s) = self.stream.take() {
            s.submit()?;
        }
        self.gpu.wait()?;
        self.since = Instant::now();
        Ok(())
    }

    pub fn take_profile(&mut self) -> Vec<(String, f64)> {
        self.profile.take().unwrap_or_default()
    }
}
