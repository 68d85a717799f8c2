//! Where higher levels run: on the GPU when an adapter exists, on the CPU reference otherwise
//! (or as forced by `--gpu` / `--cpu`), with a note saying which that the command line prints.

use super::{basis, Gpu};

/// The caller's wish.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preference {
    /// GPU if an adapter is found, else CPU.
    Auto,
    /// CPU reference only.
    Cpu,
    /// GPU or an error.
    Gpu,
}

/// The chosen backend.
pub enum Backend {
    Cpu,
    Gpu(Box<Gpu>),
}

/// The backend [`Backend::select`] chose, and why (the command line prints it).
pub struct Selected {
    pub backend: Backend,
    /// `backend: GPU, <adapter>`, or `backend: CPU (<why>)`.
    pub note: String,
}

impl Backend {
    /// Chooses as `pref` says: with [`Preference::Auto`] the CPU when no adapter exists (the
    /// note says why); with [`Preference::Gpu`] an error then. Prints nothing.
    pub fn select(pref: Preference) -> Result<Selected, super::GpuError> {
        Ok(match pref {
            Preference::Cpu => Selected {
                backend: Backend::Cpu,
                note: "backend: CPU (--cpu)".into(),
            },
            Preference::Gpu => {
                let g = Gpu::new()?;
                Selected {
                    note: format!("backend: GPU, {} (--gpu)", g.adapter),
                    backend: Backend::Gpu(Box::new(g)),
                }
            }
            Preference::Auto => match Gpu::new() {
                Ok(g) => Selected {
                    note: format!("backend: GPU, {}", g.adapter),
                    backend: Backend::Gpu(Box::new(g)),
                },
                Err(e) => Selected {
                    backend: Backend::Cpu,
                    note: format!("backend: CPU ({e})"),
                },
            },
        })
    }

    /// A host's device (`Gpu::from_device`) as the backend.
    pub fn host(gpu: Gpu) -> Backend {
        Backend::Gpu(Box::new(gpu))
    }

    pub fn name(&self) -> String {
        match self {
            Backend::Cpu => "cpu".into(),
            Backend::Gpu(g) => format!("gpu: {}", g.adapter),
        }
    }

    /// `V = Φ C` for an n × k basis and k × d coefficients (column-major faer matrices).
    pub fn decode(
        &self,
        phi: faer::MatRef<'_, f64>,
        c: faer::MatRef<'_, f64>,
    ) -> Result<faer::Mat<f64>, super::GpuError> {
        let (n, k, d) = (phi.nrows(), phi.ncols(), c.ncols());
        match self {
            Backend::Cpu => Ok(phi * c),
            Backend::Gpu(g) => {
                let pr: Vec<f32> = (0..n)
                    .flat_map(|i| (0..k).map(move |a| phi[(i, a)] as f32))
                    .collect();
                let cr: Vec<f32> = (0..k)
                    .flat_map(|a| (0..d).map(move |j| c[(a, j)] as f32))
                    .collect();
                let v = basis::decode(g, &pr, &cr, n, k, d, basis::BasisStorage::F32)?;
                Ok(faer::Mat::from_fn(n, d, |i, j| v[i * d + j] as f64))
            }
        }
    }
}
