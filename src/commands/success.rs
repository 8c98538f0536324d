//! `mechknow success`: task success checked by physics on test scenes (`sim`), as a
//! table per task or JSON.

use std::path::PathBuf;

use crate::gpu::Gpu;
use crate::infer::run::Inference;
use crate::sim::trials::{self, NetworkPlanner};
use crate::sim::{Method, SuccessOptions, SuccessReport, TrialRecord};
use crate::{Error, Result};

/// What `mechknow success` was asked to do.
#[derive(Debug, Clone)]
pub struct SuccessRequest {
    /// Checkpoint for [`Method::Network`].
    pub model: Option<PathBuf>,
    pub data: PathBuf,
    pub options: SuccessOptions,
}

/// Runs the trials; `gpu` is needed for the network method. `progress` sees each
/// trial as it ends.
pub fn success(
    gpu: Option<&Gpu>,
    request: &SuccessRequest,
    progress: &mut dyn FnMut(&TrialRecord),
) -> Result<SuccessReport> {
    request.options.validate()?;
    if !request.data.is_dir() {
        return Err(Error::Invalid(format!(
            "--data {}: not a directory (the shards written by `mechknow generate`)",
            request.data.display()
        )));
    }
    match request.options.method {
        Method::Truth => trials::run(&request.data, &request.options, None, progress),
        Method::Network => {
            let (Some(gpu), Some(model)) = (gpu, request.model.as_ref()) else {
                return Err(Error::Invalid(
                    "the network method needs a GPU and --model CKPT".into(),
                ));
            };
            // The dataset first: a dataset without source records fails before the model load.
            trials::load(&request.data, request.options.split)?;
            let inference = Inference::load(gpu, model)?;
            let planner = NetworkPlanner {
                gpu,
                inference: &inference,
            };
            trials::run(&request.data, &request.options, Some(&planner), progress)
        }
    }
}
