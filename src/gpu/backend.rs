//! Where higher levels run: on the GPU when an adapter exists, on the CPU reference otherwise
//! (or as forced by `--gpu` / `--cpu`), announced by one log line on stderr.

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

impl Backend {
    /// Chooses, and says which on stderr unless `quiet`.
    pub fn choose(pref: Preference, quiet: bool) -> Result<Backend, super::GpuError> {
        let say = |m: String| {
            if !quiet {
                eprintln!("{m}");
            }
        };
        match pref {
            Preference::Cpu => {
                say("backend: CPU (--cpu)".into());
                Ok(Backend::Cpu)
            }
            Preference::Gpu => {
                let g = Gpu::new()?;
                say(format!("backend: GPU, {} (--gpu)", g.adapter));
                Ok(Backend::Gpu(Box::new(g)))
            }
            Preference::Auto => match Gpu::new() {
                Ok(g) => {
                    say(format!("backend: GPU, {}", g.adapter));
                    Ok(Backend::Gpu(Box::new(g)))
                }
                Err(e) => {
                    say(format!("backend: CPU ({e})"));
                    Ok(Backend::Cpu)
                }
            },
        }
    }

    pub fn name(&self) -> String {
        match self {
            Backend::Cpu => "cpu".into(),
            Backend::Gpu(g) => format!("gpu: {}", g.adapter),
        }
    }

    /// `V = Φ C` for an n × k basis and k × d coefficients (column-major faer matrices).
    pub fn decode(&self, phi: faer::MatRef<'_, f64>, c: faer::MatRef<'_, f64>) -> Result<faer::Mat<f64>, super::GpuError> {
        let (n, k, d) = (phi.nrows(), phi.ncols(), c.ncols());
        match self {
            Backend::Cpu => Ok(phi * c),
            Backend::Gpu(g) => {
                let pr: Vec<f32> = (0..n).flat_map(|i| (0..k).map(move |a| phi[(i, a)] as f32)).collect();
                let cr: Vec<f32> = (0..k).flat_map(|a| (0..d).map(move |j| c[(a, j)] as f32)).collect();
                let v = basis::decode(g, &pr, &cr, n, k, d, basis::BasisStorage::F32)?;
                Ok(faer::Mat::from_fn(n, d, |i, j| v[i * d + j] as f64))
            }
        }
    }
}
