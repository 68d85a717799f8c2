//! Pooled device buffers: the wrappers' temporaries (uploads, outputs, readback staging) are
//! taken from a free list by size class and usage and go back to it when dropped, so a loop of
//! `run` calls (an animation's frames, a benchmark, an editor's live preview) stops allocating
//! after its first pass.
//!
//! The rule that keeps reuse safe: **drop a [`Pooled`] buffer that the queue writes
//! (`COPY_DST`: uploads) only after the commands that use it have been submitted.** The next
//! holder may write it with `queue.write_buffer`, which runs before any command buffer
//! submitted after it — before a use still being recorded into an unsubmitted encoder, but
//! after every submitted one. Scratch buffers that only kernels write ([`super::Gpu::scratch`]:
//! no `COPY_DST`, a usage of their own in the pool) can go back as soon as their commands are
//! recorded: every holder writes before it reads, in command order, and wgpu orders the uses
//! with barriers. The wrappers' conveniences drop their uploads after the readback.
//!
//! Size classes: a request is rounded up to `2^e · {1, 1¼, 1½, 1¾}` (at least 256 bytes), so a
//! buffer serves any request within 25 % below its size; bind it with [`Pooled::binding`]
//! (exactly the requested bytes, which keeps a rounded-up buffer under the device's binding
//! limit). Idle buffers are kept up to [`BufferPool::set_idle_limit`] bytes (512 MiB by
//! default); one returned beyond that is freed instead.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// A buffer on loan from the [`BufferPool`] of a [`super::Gpu`]; it goes back when dropped.
pub struct Pooled<'a> {
    buffer: Option<wgpu::Buffer>,
    /// The bytes asked for (the buffer may be larger: its size class).
    pub len: u64,
    pool: &'a BufferPool,
}

impl Pooled<'_> {
    /// Drops the buffer without giving it back (one whose state is unknown, e.g. a staging
    /// buffer whose readback failed half-way and may still be mapped).
    pub fn discard(mut self) {
        self.buffer.take();
    }

    /// A binding of exactly the requested bytes.
    pub fn binding(&self) -> wgpu::BindingResource<'_> {
        wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: self,
            offset: 0,
            size: std::num::NonZeroU64::new(self.len),
        })
    }
}

impl std::ops::Deref for Pooled<'_> {
    type Target = wgpu::Buffer;
    fn deref(&self) -> &wgpu::Buffer {
        self.buffer
            .as_ref()
            .expect("a pooled buffer is present until dropped")
    }
}

impl Drop for Pooled<'_> {
    fn drop(&mut self) {
        if let Some(b) = self.buffer.take() {
            self.pool.give_back(b);
        }
    }
}

/// Counters of a [`BufferPool`] since its creation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Buffers created because no idle one of the class was free.
    pub created: u64,
    /// Requests served by an idle buffer.
    pub reused: u64,
    /// Bytes held idle now.
    pub idle_bytes: u64,
}

/// Free lists of device buffers by (size class, usage).
pub struct BufferPool {
    free: Mutex<HashMap<(u64, wgpu::BufferUsages), Vec<wgpu::Buffer>>>,
    idle_bytes: AtomicU64,
    idle_limit: AtomicU64,
    created: AtomicU64,
    reused: AtomicU64,
}

/// The size class of a request: the smallest `2^e · m/4` (m = 4…7) at least `bytes`, ≥ 256.
pub fn size_class(bytes: u64) -> u64 {
    let b = bytes.max(256);
    let e = 63 - b.leading_zeros() as u64; // 2^e ≤ b < 2^(e+1)
    let quarter = 1u64 << (e - 2);
    b.div_ceil(quarter) * quarter
}

impl Default for BufferPool {
    fn default() -> Self {
        BufferPool {
            free: Mutex::new(HashMap::new()),
            idle_bytes: AtomicU64::new(0),
            idle_limit: AtomicU64::new(512 << 20),
            created: AtomicU64::new(0),
            reused: AtomicU64::new(0),
        }
    }
}

impl BufferPool {
    /// A buffer of at least `bytes` with exactly `usage`, idle or new.
    pub fn take<'a>(
        &'a self,
        device: &wgpu::Device,
        label: &str,
        bytes: u64,
        usage: wgpu::BufferUsages,
    ) -> Pooled<'a> {
        // Rounded up to the class, or exact where the class would pass the device's largest buffer.
        let class = if size_class(bytes) <= device.limits().max_buffer_size {
            size_class(bytes)
        } else {
            bytes.div_ceil(4) * 4
        };
        let idle = self
            .free
            .lock()
            .expect("buffer pool")
            .get_mut(&(class, usage))
            .and_then(|v| v.pop());
        let buffer = match idle {
            Some(b) => {
                self.idle_bytes.fetch_sub(class, Ordering::Relaxed);
                self.reused.fetch_add(1, Ordering::Relaxed);
                b
            }
            None => {
                self.created.fetch_add(1, Ordering::Relaxed);
                device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: class,
                    usage,
                    mapped_at_creation: false,
                })
            }
        };
        Pooled {
            buffer: Some(buffer),
            len: bytes.max(4),
            pool: self,
        }
    }

    fn give_back(&self, b: wgpu::Buffer) {
        let class = b.size();
        if self.idle_bytes.load(Ordering::Relaxed) + class > self.idle_limit.load(Ordering::Relaxed)
        {
            return; // dropped: freed once the device is done with it
        }
        self.idle_bytes.fetch_add(class, Ordering::Relaxed);
        self.free
            .lock()
            .expect("buffer pool")
            .entry((class, b.usage()))
            .or_default()
            .push(b);
    }

    /// Keeps at most `bytes` of idle buffers (already idle ones beyond it are freed now).
    pub fn set_idle_limit(&self, bytes: u64) {
        self.idle_limit.store(bytes, Ordering::Relaxed);
        if self.idle_bytes.load(Ordering::Relaxed) > bytes {
            self.trim();
        }
    }

    /// Frees every idle buffer.
    pub fn trim(&self) {
        self.free.lock().expect("buffer pool").clear();
        self.idle_bytes.store(0, Ordering::Relaxed);
    }

    pub fn stats(&self) -> PoolStats {
        PoolStats {
            created: self.created.load(Ordering::Relaxed),
            reused: self.reused.load(Ordering::Relaxed),
            idle_bytes: self.idle_bytes.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::size_class;

    #[test]
    fn size_classes_round_up_by_at_most_a_quarter() {
        assert_eq!(size_class(0), 256);
        assert_eq!(size_class(256), 256);
        assert_eq!(size_class(257), 320);
        assert_eq!(size_class(1000), 1024);
        assert_eq!(size_class(1025), 1280);
        assert_eq!(size_class(168_000_000), 201_326_592); // 1.5 · 2^27
        for b in [1u64, 300, 4097, 65_537, 1 << 20, 123_456_789, 3 << 30] {
            let c = size_class(b);
            assert!(c >= b && c >= 256, "{b} → {c}");
            assert!(
                c as f64 <= (b.max(256) as f64) * 1.25 + 1.0,
                "{b} → {c}: more than 25 % over"
            );
            assert_eq!(size_class(c), c, "a class is its own class");
        }
    }
}
