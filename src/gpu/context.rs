use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::reflect;
use super::shaders::Shader;
use crate::error::{Error, Result};

/// Kernel variants are chosen per adapter class, by measurement (see `mechknow bench`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum AdapterClass {
    /// A CPU rasteriser such as lavapipe or llvmpipe: SIMD lanes along x,
    /// expensive barriers, so register-blocked kernels without workgroup memory win.
    Software,
    /// A real GPU: workgroup tiling and many invocations win.
    Hardware,
}

/// What the user asked for; `Default` means "best available".
#[derive(Debug, Clone, Default)]
pub struct AdapterChoice {
    /// Case-insensitive substring of the adapter name (`--adapter`, `MECHKNOW_ADAPTER`).
    pub name: Option<String>,
    /// Force a kernel class instead of deriving it from the device type (`MECHKNOW_KERNELS=software|hardware`).
    pub class: Option<AdapterClass>,
    /// Backends to consider (`--backend`); `None` means `WGPU_BACKEND` or all.
    pub backends: Option<wgpu::Backends>,
}

impl AdapterChoice {
    /// Reads `MECHKNOW_ADAPTER` (or wgpu's `WGPU_ADAPTER_NAME`) and `MECHKNOW_KERNELS`;
    /// an unknown `MECHKNOW_KERNELS` value is an error, not silently ignored.
    pub fn from_env() -> Result<Self> {
        let name = std::env::var("MECHKNOW_ADAPTER")
            .or_else(|_| std::env::var("WGPU_ADAPTER_NAME"))
            .ok()
            .filter(|s| !s.is_empty());
        let class = parse_kernels(std::env::var("MECHKNOW_KERNELS").ok().as_deref())?;
        Ok(AdapterChoice {
            name,
            class,
            backends: None,
        })
    }
}

/// The value of `MECHKNOW_KERNELS`: unset or empty means "from the device type".
fn parse_kernels(value: Option<&str>) -> Result<Option<AdapterClass>> {
    match value {
        None | Some("") => Ok(None),
        Some("software") => Ok(Some(AdapterClass::Software)),
        Some("hardware") => Ok(Some(AdapterClass::Hardware)),
        Some(other) => Err(Error::Invalid(format!(
            "MECHKNOW_KERNELS={other:?}: expected \"software\" or \"hardware\" (or unset, to derive the kernels from the device type)"
        ))),
    }
}

/// The facts about the open adapter that commands print and benches record.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GpuInfo {
    /// The adapter's name, as wgpu reports it.
    pub name: String,
    /// The wgpu backend (Vulkan, Gl, ...).
    pub backend: String,
    /// Cpu, DiscreteGpu, IntegratedGpu, ...
    pub device_type: String,
    /// The driver and its version.
    pub driver: String,
    /// Which kernel variants run: software or hardware.
    pub class: AdapterClass,
    /// Whether the subgroup kernels can run.
    pub subgroups: bool,
    /// Invocations per subgroup (0 without subgroups).
    pub subgroup_size: u32,
    /// Whether timestamp queries time the dispatches.
    pub timestamps: bool,
    /// The largest storage binding, in bytes.
    pub max_storage_binding_bytes: u64,
}

impl std::fmt::Display for GpuInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({}, {}, {} kernels{})",
            self.name,
            self.backend,
            self.device_type,
            match self.class {
                AdapterClass::Software => "software",
                AdapterClass::Hardware => "hardware",
            },
            if self.driver.is_empty() {
                String::new()
            } else {
                format!(", driver {}", self.driver)
            }
        )
    }
}

#[derive(Hash, PartialEq, Eq, Clone)]
struct PipelineKey {
    shader: &'static str,
    entry: String,
    constants: Vec<(String, u64)>,
}

/// A compiled entry point and the bindings its WGSL declares, which every
/// dispatch of it is checked against ([`reflect::check_dispatch`]).
#[derive(Clone)]
pub struct Kernel {
    pub(super) pipeline: Arc<wgpu::ComputePipeline>,
    pub(super) entry: Arc<str>,
    pub(super) slots: Arc<[reflect::Slot]>,
}

impl Kernel {
    /// The entry point's name.
    pub fn entry(&self) -> &str {
        &self.entry
    }

    /// The bindings of group 0 the entry point uses.
    pub fn slots(&self) -> &[reflect::Slot] {
        &self.slots
    }
}

/// One device and queue for the whole process; pipelines are built once and cached.
pub struct Gpu {
    /// The wgpu device.
    pub device: wgpu::Device,
    /// Its one queue.
    pub queue: wgpu::Queue,
    /// What commands print about the adapter.
    pub info: GpuInfo,
    /// The limits the device was opened with.
    pub limits: wgpu::Limits,
    /// The features the device was opened with.
    pub features: wgpu::Features,
    modules: Mutex<HashMap<&'static str, Arc<wgpu::ShaderModule>>>,
    pipelines: Mutex<HashMap<PipelineKey, Kernel>>,
    /// Each shader's bindings per entry point, reflected once per shader.
    reflections: Mutex<HashMap<&'static str, Arc<reflect::ShaderSlots>>>,
    /// wgpu reports validation errors through a callback; we keep the first
    /// one and turn it into an `Error` at the next synchronisation point.
    device_error: Arc<Mutex<Option<String>>>,
    bounds_checks: bool,
    /// Buffers handed out by `Gpu::output`, recycled once no tensor holds them.
    pub(super) output_pool: Mutex<Vec<Arc<wgpu::Buffer>>>,
    /// `MECHKNOW_POISON_OUTPUTS=1`: fill every `Gpu::output` with NaN bits (tests).
    pub(super) poison_outputs: bool,
}

/// The limits every kernel of this crate stays within; checked once at startup.
const NEEDED_STORAGE_BUFFERS: u32 = 8;
const NEEDED_INVOCATIONS: u32 = 256;
const NEEDED_WORKGROUP_STORAGE: u32 = 16 * 1024;

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let ty = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    };
    // Vulkan compute on lavapipe beats GL compute on llvmpipe; prefer native APIs.
    let backend = match info.backend {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        wgpu::Backend::Gl => 1,
        _ => 2,
    };
    (ty, backend)
}

/// `Err` naming the first limit of `limits` too small for our kernels.
fn check_limits(adapter: &str, limits: &wgpu::Limits) -> Result<()> {
    let needs: [(&'static str, u32, u32); 4] = [
        (
            "max_storage_buffers_per_shader_stage",
            limits.max_storage_buffers_per_shader_stage,
            NEEDED_STORAGE_BUFFERS,
        ),
        (
            "max_compute_invocations_per_workgroup",
            limits.max_compute_invocations_per_workgroup,
            NEEDED_INVOCATIONS,
        ),
        (
            "max_compute_workgroup_size_x",
            limits.max_compute_workgroup_size_x,
            NEEDED_INVOCATIONS,
        ),
        (
            "max_compute_workgroup_storage_size",
            limits.max_compute_workgroup_storage_size,
            NEEDED_WORKGROUP_STORAGE,
        ),
    ];
    for (limit, have, need) in needs {
        if have < need {
            return Err(Error::LimitTooSmall {
                adapter: adapter.to_string(),
                limit,
                have: have as u64,
                need: need as u64,
            });
        }
    }
    Ok(())
}

/// The backends in force (`backends`, else `WGPU_BACKEND`, else all) and
/// their adapters, best first.
fn sorted_adapters(backends: Option<wgpu::Backends>) -> (wgpu::Backends, Vec<wgpu::Adapter>) {
    ensure_runtime_dir();
    let backends = backends
        .or_else(wgpu::Backends::from_env)
        .unwrap_or(wgpu::Backends::all());
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    desc.flags = wgpu::InstanceFlags::from_env_or_default();
    let instance = wgpu::Instance::new(desc);
    let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
    adapters.sort_by_key(|a| rank(&a.get_info()));
    (backends, adapters)
}

/// The Vulkan loader prints "error: XDG_RUNTIME_DIR is invalid or not set in the
/// environment." (twice) when the variable is unset, which scripts that look for
/// "error:" take for a failure. When it is unset, a private directory (mode 0700,
/// owned by this user) under the temp dir is created and set, once per process,
/// before the first wgpu instance.
fn ensure_runtime_dir() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|v| !v.is_empty()) {
            return;
        }
        if let Some(dir) = private_runtime_dir() {
            std::env::set_var("XDG_RUNTIME_DIR", dir);
        }
    });
}

/// `$TMPDIR/mechknow-runtime-UID`, created 0700; `None` when it cannot be made or is
/// not a private directory of this user (then the variable stays unset).
#[cfg(target_os = "linux")]
pub(crate) fn private_runtime_dir() -> Option<std::path::PathBuf> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    // This process's uid without libc: /proc/self belongs to it.
    let uid = std::fs::metadata("/proc/self").ok()?.uid();
    let dir = std::env::temp_dir().join(format!("mechknow-runtime-{uid}"));
    match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(_) => return None,
    }
    // Not followed: a symlink or another user's directory planted there is refused.
    let meta = std::fs::symlink_metadata(&dir).ok()?;
    let private = meta.is_dir() && meta.uid() == uid && meta.permissions().mode() & 0o777 == 0o700;
    private.then_some(dir)
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn private_runtime_dir() -> Option<std::path::PathBuf> {
    None
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type)
}

impl Gpu {
    /// Opens the best adapter: hardware first, then software (lavapipe, then
    /// llvmpipe on GL). `WGPU_BACKEND` restricts the backends, `choice.name` the adapter.
    pub fn new(choice: &AdapterChoice) -> Result<Gpu> {
        let (backends, adapters) = sorted_adapters(choice.backends);
        if adapters.is_empty() {
            return Err(Error::NoAdapter {
                reason: format!("no adapter on backends {backends:?}"),
                tried: "Vulkan, GL (EGL), Metal, DX12 as enabled by WGPU_BACKEND".into(),
            });
        }
        let tried: Vec<String> = adapters.iter().map(|a| describe(&a.get_info())).collect();
        let candidates: Vec<wgpu::Adapter> = match &choice.name {
            Some(name) => {
                let needle = name.to_lowercase();
                let hits: Vec<_> = adapters
                    .into_iter()
                    .filter(|a| a.get_info().name.to_lowercase().contains(&needle))
                    .collect();
                if hits.is_empty() {
                    return Err(Error::NoAdapter {
                        reason: format!("no adapter name contains '{name}'"),
                        tried: tried.join("; "),
                    });
                }
                hits
            }
            None => adapters,
        };
        let mut failures = Vec::new();
        for adapter in candidates {
            match Self::open(adapter, choice) {
                Ok(gpu) => return Ok(gpu),
                Err(e) => failures.push(e.to_string()),
            }
        }
        Err(Error::NoAdapter {
            reason: failures.join("; "),
            tried: tried.join("; "),
        })
    }

    fn open(adapter: wgpu::Adapter, choice: &AdapterChoice) -> Result<Gpu> {
        let info = adapter.get_info();
        let limits = adapter.limits();
        let name = describe(&info);
        check_limits(&name, &limits)?;

        let wanted = wgpu::Features::SUBGROUP | wgpu::Features::TIMESTAMP_QUERY;
        let features = adapter.features() & wanted;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("mechknow"),
            required_features: features,
            // Ask for everything the adapter offers: big point clouds need big bindings.
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::Device(format!("{name}: request_device failed: {e}")))?;

        let device_error = Arc::new(Mutex::new(None::<String>));
        let sink = device_error.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut slot = sink.lock().unwrap_or_else(|p| p.into_inner());
            if slot.is_none() {
                *slot = Some(e.to_string());
            }
        }));

        let software = info.device_type == wgpu::DeviceType::Cpu
            || info.name.to_lowercase().contains("llvmpipe")
            || info.name.to_lowercase().contains("lavapipe")
            || info.name.to_lowercase().contains("swiftshader");
        let class = choice.class.unwrap_or(if software {
            AdapterClass::Software
        } else {
            AdapterClass::Hardware
        });
        let subgroups = features.contains(wgpu::Features::SUBGROUP)
            && info.subgroup_min_size == info.subgroup_max_size
            && info.subgroup_min_size >= 4;
        let gpu_info = GpuInfo {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: info.driver_info.clone(),
            class,
            subgroups,
            subgroup_size: if subgroups { info.subgroup_min_size } else { 0 },
            timestamps: features.contains(wgpu::Features::TIMESTAMP_QUERY),
            max_storage_binding_bytes: limits.max_storage_buffer_binding_size,
        };
        Ok(Gpu {
            device,
            queue,
            info: gpu_info,
            limits,
            features,
            modules: Mutex::new(HashMap::new()),
            pipelines: Mutex::new(HashMap::new()),
            reflections: Mutex::new(HashMap::new()),
            output_pool: Mutex::new(Vec::new()),
            poison_outputs: std::env::var("MECHKNOW_POISON_OUTPUTS").is_ok_and(|v| v == "1"),
            device_error,
            bounds_checks: std::env::var("MECHKNOW_SHADER_CHECKS").is_ok_and(|v| v == "1"),
        })
    }

    /// The GPU of this process, from the environment (`WGPU_BACKEND`,
    /// `MECHKNOW_ADAPTER`, `MECHKNOW_KERNELS`).
    pub fn from_env() -> Result<Gpu> {
        Gpu::new(&AdapterChoice::from_env()?)
    }

    /// Every adapter wgpu can see on `backends`, best first, as "name (backend, type)".
    pub fn list_adapters(backends: Option<wgpu::Backends>) -> Vec<String> {
        let (_, adapters) = sorted_adapters(backends);
        adapters.iter().map(|a| describe(&a.get_info())).collect()
    }

    /// The kernel class in use (see [`GpuInfo::class`]).
    pub fn class(&self) -> AdapterClass {
        self.info.class
    }

    fn module(&self, shader: &Shader) -> Arc<wgpu::ShaderModule> {
        let mut modules = self.modules.lock().unwrap_or_else(|p| p.into_inner());
        modules
            .entry(shader.name)
            .or_insert_with(|| {
                let desc = wgpu::ShaderModuleDescriptor {
                    label: Some(shader.name),
                    source: wgpu::ShaderSource::Wgsl(shader.source.into()),
                };
                let module = if self.bounds_checks {
                    self.device.create_shader_module(desc)
                } else {
                    // SAFETY: every kernel's indexing is exercised against its
                    // CPU twin in the test suite (also with MECHKNOW_SHADER_CHECKS=1),
                    // and launch code validates shapes before dispatch.
                    unsafe {
                        self.device.create_shader_module_trusted(
                            desc,
                            wgpu::ShaderRuntimeChecks::unchecked(),
                        )
                    }
                };
                Arc::new(module)
            })
            .clone()
    }

    /// The compute pipeline for `shader`'s `entry` with pipeline-overridable
    /// `constants`, built on first use and cached for the process.
    pub fn pipeline(
        &self,
        shader: &Shader,
        entry: &str,
        constants: &[(&str, f64)],
    ) -> Result<Kernel> {
        if shader.needs_subgroups && !self.info.subgroups {
            return Err(Error::Invalid(format!(
                "shader {} needs subgroup operations, which adapter '{}' lacks",
                shader.name, self.info.name
            )));
        }
        let key = PipelineKey {
            shader: shader.name,
            entry: entry.to_string(),
            constants: constants
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_bits()))
                .collect(),
        };
        if let Some(p) = self
            .pipelines
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&key)
        {
            return Ok(p.clone());
        }
        let module = self.module(shader);
        self.check_device_error().map_err(|e| {
            // The compiler counts lines of the assembled source.
            Error::Device(format!(
                "compiling shader {}: {e} ({})",
                shader.name,
                shader.layout()
            ))
        })?;
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    // Our kernels initialise the workgroup memory they read.
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            });
        self.check_device_error()?;
        let kernel = Kernel {
            pipeline: Arc::new(pipeline),
            entry: entry.into(),
            slots: self.entry_slots(shader, entry)?,
        };
        self.pipelines
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(key, kernel.clone());
        Ok(kernel)
    }

    /// The bindings `entry` of `shader` uses ([`reflect::shader_slots`], cached per
    /// shader).
    fn entry_slots(&self, shader: &Shader, entry: &str) -> Result<Arc<[reflect::Slot]>> {
        let cached = self
            .reflections
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(shader.name)
            .cloned();
        let slots = match cached {
            Some(s) => s,
            None => {
                let s = Arc::new(reflect::shader_slots(shader)?);
                self.reflections
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(shader.name, s.clone());
                s
            }
        };
        slots.get(entry).cloned().ok_or_else(|| {
            Error::Device(format!(
                "reflecting shader {}: no entry point '{entry}'",
                shader.name
            ))
        })
    }

    /// Returns (and clears) the first device error wgpu reported since the last check.
    pub fn check_device_error(&self) -> Result<()> {
        match self
            .device_error
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take()
        {
            Some(e) => Err(Error::Device(e)),
            None => Ok(()),
        }
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Device(format!("poll failed: {e}")))?;
        self.check_device_error()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_limits_name_the_failing_limit() {
        let err = check_limits("tiny", &wgpu::Limits::downlevel_webgl2_defaults()).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("max_storage_buffers_per_shader_stage") && text.contains("tiny"),
            "{text}"
        );
        check_limits("webgpu", &wgpu::Limits::default()).unwrap();
    }

    #[test]
    fn mechknow_kernels_values() {
        assert_eq!(parse_kernels(None).unwrap(), None);
        assert_eq!(parse_kernels(Some("")).unwrap(), None);
        assert_eq!(
            parse_kernels(Some("software")).unwrap(),
            Some(AdapterClass::Software)
        );
        assert_eq!(
            parse_kernels(Some("hardware")).unwrap(),
            Some(AdapterClass::Hardware)
        );
        let e = parse_kernels(Some("gpu")).unwrap_err().to_string();
        assert!(
            e.contains("MECHKNOW_KERNELS") && e.contains("hardware"),
            "{e}"
        );
    }
}
