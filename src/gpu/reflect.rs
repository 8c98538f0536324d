//! What a kernel's WGSL declares at its bindings, read by naga from the shader the
//! pipeline was built from: the host side of every dispatch is checked against it
//! ([`check_dispatch`]), so a slot number or a parameter struct that drifted from the
//! shader is an error naming the op and the slot, not a wgpu validation panic or a
//! kernel reading the wrong buffer.

use std::collections::HashMap;
use std::sync::Arc;

use crate::error::{Error, Result};

use super::shaders::Shader;

/// What one binding of group 0 holds, as the entry point uses it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlotKind {
    /// A uniform struct (the dispatch parameters).
    Uniform {
        /// The struct's size in WGSL.
        bytes: u32,
    },
    /// A storage buffer.
    Storage {
        /// `read_write` (true) or `read` (false).
        writable: bool,
    },
}

/// One binding an entry point uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    /// `@binding(n)` in group 0.
    pub binding: u32,
    /// What it holds.
    pub kind: SlotKind,
}

/// A shader's entry points and the bindings each uses ([`shader_slots`]).
pub type ShaderSlots = HashMap<String, Arc<[Slot]>>;

/// The bindings of group 0 that each entry point of `shader` uses (directly or
/// through the functions it calls), in binding order, by entry point name: one naga
/// parse for the whole shader. A binding an entry point never touches is left out
/// of its list: wgpu's derived layout leaves it out too.
pub fn shader_slots(shader: &Shader) -> Result<ShaderSlots> {
    let fail = |what: String| Error::Device(format!("reflecting shader {}: {what}", shader.name));
    let module = naga::front::wgsl::parse_str(shader.source)
        .map_err(|e| fail(e.emit_to_string(shader.source)))?;
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| fail(format!("{e:?}")))?;
    let mut out = HashMap::new();
    for (index, entry) in module.entry_points.iter().enumerate() {
        let uses = info.get_entry_point(index);
        let mut slots = Vec::new();
        for (handle, var) in module.global_variables.iter() {
            let Some(binding) = &var.binding else {
                continue;
            };
            if binding.group != 0 || uses[handle].is_empty() {
                continue;
            }
            let kind = match var.space {
                naga::AddressSpace::Uniform => SlotKind::Uniform {
                    bytes: module.types[var.ty].inner.size(module.to_ctx()),
                },
                naga::AddressSpace::Storage { access } => SlotKind::Storage {
                    writable: access.contains(naga::StorageAccess::STORE),
                },
                other => return Err(fail(format!("binding {} is in {other:?}", binding.binding))),
            };
            slots.push(Slot {
                binding: binding.binding,
                kind,
            });
        }
        slots.sort_by_key(|s| s.binding);
        out.insert(entry.name.clone(), slots.into());
    }
    Ok(out)
}

/// `slots` as "0 uniform (16 bytes), 1 read, 2 read_write", for errors.
pub fn describe(slots: &[Slot]) -> String {
    let each = slots.iter().map(|s| match s.kind {
        SlotKind::Uniform { bytes } => format!("{} uniform ({bytes} bytes)", s.binding),
        SlotKind::Storage { writable: false } => format!("{} read", s.binding),
        SlotKind::Storage { writable: true } => format!("{} read_write", s.binding),
    });
    each.collect::<Vec<_>>().join(", ")
}

/// A buffer given to a dispatch: binding, an identity (equal for the same buffer)
/// and size in bytes.
pub type Bound = (u32, usize, u64);

/// Checks one dispatch's host side against its entry point's `slots`: `params`
/// (the uniform at binding 0, empty for none) as large as the WGSL struct after
/// padding to 16 bytes; each of `buffers` at a binding the entry point uses
/// (storage, or a uniform array past binding 0 no smaller than it), every such
/// binding given once, and no buffer bound twice where one of the two is written.
/// `op` and `entry` name the dispatch in errors.
pub fn check_dispatch(
    op: &'static str,
    entry: &str,
    slots: &[Slot],
    params: usize,
    buffers: &[Bound],
) -> Result<()> {
    let fail = |message: String| {
        Err(Error::Binding {
            op,
            entry: entry.to_string(),
            message,
            slots: describe(slots),
        })
    };
    let params_slot = slots.iter().find_map(|s| match s.kind {
        SlotKind::Uniform { bytes } if s.binding == 0 => Some(bytes),
        _ => None,
    });
    match params_slot {
        Some(bytes) => {
            let padded = params.div_ceil(16) * 16;
            if padded != bytes.div_ceil(16) as usize * 16 {
                return fail(format!(
                    "the parameters are {params} bytes, the shader's uniform struct {bytes}"
                ));
            }
        }
        None if params > 0 => {
            return fail(format!(
                "{params} bytes of parameters, but the entry point reads no uniform at binding 0"
            ))
        }
        None => {}
    }
    for (i, &(binding, buffer, size)) in buffers.iter().enumerate() {
        let Some(slot) = slots.iter().find(|s| s.binding == binding) else {
            return fail(format!(
                "binding {binding} is given a buffer, but the entry point uses no such binding"
            ));
        };
        let writable = match slot.kind {
            SlotKind::Uniform { .. } if binding == 0 => {
                return fail("binding 0 is the parameters' uniform, not a buffer's".into())
            }
            SlotKind::Uniform { bytes } if size < u64::from(bytes) => {
                return fail(format!(
                    "binding {binding} is a uniform of {bytes} bytes, given a buffer of {size}"
                ))
            }
            SlotKind::Uniform { .. } => false,
            SlotKind::Storage { writable } => writable,
        };
        if buffers[..i].iter().any(|b| b.0 == binding) {
            return fail(format!("binding {binding} is given twice"));
        }
        for &(other, other_buffer, _) in &buffers[..i] {
            let other_writable = slots
                .iter()
                .any(|s| s.binding == other && s.kind == SlotKind::Storage { writable: true });
            if other_buffer == buffer && (writable || other_writable) {
                return fail(format!(
                    "one buffer is bound at {other} and {binding}, and written through one of them"
                ));
            }
        }
    }
    if let Some(missing) = slots
        .iter()
        .find(|s| s.binding != 0 && !buffers.iter().any(|b| b.0 == s.binding))
    {
        return fail(format!("binding {} is given no buffer", missing.binding));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SLOTS: [Slot; 4] = [
        Slot {
            binding: 0,
            kind: SlotKind::Uniform { bytes: 12 },
        },
        Slot {
            binding: 1,
            kind: SlotKind::Storage { writable: false },
        },
        Slot {
            binding: 2,
            kind: SlotKind::Storage { writable: true },
        },
        Slot {
            binding: 3,
            kind: SlotKind::Uniform { bytes: 64 },
        },
    ];

    fn check(params: usize, buffers: &[(u32, usize)]) -> std::result::Result<(), String> {
        let bound: Vec<Bound> = buffers.iter().map(|&(b, id)| (b, id, 64)).collect();
        check_dispatch("op::test", "k", &SLOTS, params, &bound).map_err(|e| e.to_string())
    }

    #[test]
    fn a_dispatch_that_fits_its_shader_passes() {
        assert_eq!(check(16, &[(1, 7), (2, 8), (3, 9)]), Ok(()));
        // A 12-byte struct is padded to 16 in the uniform, as on the host; one
        // buffer may be read at two bindings.
        assert_eq!(check(12, &[(2, 8), (1, 7), (3, 7)]), Ok(()));
    }

    #[test]
    fn drifted_slots_and_parameters_are_named() {
        let e = check(16, &[(1, 7), (4, 8), (3, 9)]).unwrap_err();
        assert!(e.contains("op::test") && e.contains("binding 4"), "{e}");
        assert!(
            e.contains("0 uniform (12 bytes), 1 read, 2 read_write, 3 uniform (64 bytes)"),
            "{e}"
        );
        let e = check(16, &[(1, 7), (3, 9)]).unwrap_err();
        assert!(e.contains("binding 2 is given no buffer"), "{e}");
        let e = check(32, &[(1, 7), (2, 8), (3, 9)]).unwrap_err();
        assert!(e.contains("32 bytes") && e.contains("12"), "{e}");
        let e = check(0, &[(1, 7), (2, 8), (3, 9)]).unwrap_err();
        assert!(e.contains("0 bytes"), "{e}");
        let e = check(16, &[(1, 7), (2, 7), (3, 9)]).unwrap_err();
        assert!(e.contains("bound at 1 and 2"), "{e}");
        let e = check(16, &[(0, 7), (1, 7), (2, 8), (3, 9)]).unwrap_err();
        assert!(e.contains("binding 0 is the parameters"), "{e}");
        let e = check(16, &[(1, 7), (1, 9), (2, 8), (3, 9)]).unwrap_err();
        assert!(e.contains("binding 1 is given twice"), "{e}");
        let small = [(1, 7, 64), (2, 8, 64), (3, 9, 48)];
        let e = check_dispatch("op::test", "k", &SLOTS, 16, &small)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("uniform of 64 bytes, given a buffer of 48"),
            "{e}"
        );
        let e = check_dispatch("op::none", "k", &SLOTS[1..], 16, &[(1, 7, 4), (2, 8, 4)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("reads no uniform"), "{e}");
    }
}
