//! A pool of region-sized buffers kept by the [`crate::Estimator`] across regions and photos.

use rustfft::num_complex::Complex64;

/// Buffers of region-sized sample and spectrum arrays, handed out again after use: the centre
/// part's arrays are megasamples each, and fresh ones are page-faulted in and zeroed on every
/// photo. A buffer from the pool is empty, with at least the capacity asked for.
#[derive(Default)]
pub struct Pool {
    real: std::cell::RefCell<Vec<Vec<f64>>>,
    complex: std::cell::RefCell<Vec<Vec<Complex64>>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Pool")
    }
}

/// Most buffers of each kind a [`Pool`] keeps.
const POOL_BUFFERS: usize = 16;

/// The smallest buffer of `free` with capacity ≥ `len`, emptied, or a new one.
fn take_fitting<T>(free: &mut Vec<Vec<T>>, len: usize) -> Vec<T> {
    let best = free
        .iter()
        .enumerate()
        .filter(|(_, v)| v.capacity() >= len)
        .min_by_key(|(_, v)| v.capacity())
        .map(|(i, _)| i);
    match best {
        Some(i) => {
            let mut v = free.swap_remove(i);
            v.clear();
            v
        }
        None => Vec::with_capacity(len),
    }
}

/// Keeps `v` in `free`, replacing the smallest kept buffer when full.
fn keep<T>(free: &mut Vec<Vec<T>>, v: Vec<T>) {
    if v.capacity() == 0 {
        return;
    }
    if free.len() < POOL_BUFFERS {
        free.push(v);
    } else if let Some((i, _)) = free
        .iter()
        .enumerate()
        .min_by_key(|(_, b)| b.capacity())
        .filter(|(_, b)| b.capacity() < v.capacity())
    {
        free[i] = v;
    }
}

impl Pool {
    /// An empty real buffer with capacity for `len` samples.
    pub fn real(&self, len: usize) -> Vec<f64> {
        take_fitting(&mut self.real.borrow_mut(), len)
    }

    /// An empty complex buffer with capacity for `len` bins.
    pub fn complex(&self, len: usize) -> Vec<Complex64> {
        take_fitting(&mut self.complex.borrow_mut(), len)
    }

    /// Returns a real buffer for reuse.
    pub fn give_real(&self, v: Vec<f64>) {
        keep(&mut self.real.borrow_mut(), v);
    }

    /// Returns a complex buffer for reuse.
    pub fn give_complex(&self, v: Vec<Complex64>) {
        keep(&mut self.complex.borrow_mut(), v);
    }
}
