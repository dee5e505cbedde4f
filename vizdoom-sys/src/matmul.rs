//! A bounds-checked single-precision matrix product over the `gemm` crate, for the trainer's
//! CPU kernels (feature `matmul`). It lives here because `gemm::gemm` takes raw pointers,
//! and this crate is the project's one home for `unsafe`.

/// A row-major view into a slice, possibly transposed (through its strides).
#[derive(Clone, Copy)]
pub struct MatRef<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// `rows x cols`, row-major and contiguous.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transpose: same data, strides swapped.
    pub fn t(self) -> Self {
        Self {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    /// Whether every element the shape and strides name lies inside the slice.
    fn fits(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride
                < self.data.len()
    }
}

/// `dst = [dst +] a × b` for a contiguous row-major `dst` of `a.rows × b.cols`.
/// `parallel` lets gemm split the product over the current rayon pool.
///
/// # Panics
/// When the inner dimensions differ, `dst` is too short, or a view does not fit its slice.
pub fn gemm_into(dst: &mut [f32], accumulate: bool, a: MatRef, b: MatRef, parallel: bool) {
    let (m, n, k) = (a.rows, b.cols, a.cols);
    assert!(b.rows == k && dst.len() >= m * n && a.fits() && b.fits());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(0.0);
        }
        return;
    }
    let parallelism = if parallel && rayon::current_num_threads() > 1 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the asserts above keep every index gemm forms from these shapes and
    // strides inside the three slices, and `dst` is borrowed mutably, apart from a and b.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_plain_transposed_and_accumulated() {
        // a = [[1, 2, 3], [4, 5, 6]], b = [[1, 0], [0, 1], [1, 1]]
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = [1.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let mut dst = [0f32; 4];
        gemm_into(
            &mut dst,
            false,
            MatRef::new(&a, 2, 3),
            MatRef::new(&b, 3, 2),
            false,
        );
        assert_eq!(dst, [4.0, 5.0, 10.0, 11.0]);
        gemm_into(
            &mut dst,
            true,
            MatRef::new(&a, 2, 3),
            MatRef::new(&b, 3, 2),
            false,
        );
        assert_eq!(dst, [8.0, 10.0, 20.0, 22.0]);
        // a^T a is 3x3 and symmetric.
        let mut ata = [0f32; 9];
        let view = MatRef::new(&a, 2, 3);
        gemm_into(&mut ata, false, view.t(), view, false);
        assert_eq!(ata, [17.0, 22.0, 27.0, 22.0, 29.0, 36.0, 27.0, 36.0, 45.0]);
    }

    #[test]
    #[should_panic]
    fn a_view_past_its_slice_is_refused() {
        let short = [1.0f32; 5];
        let mut dst = [0f32; 4];
        gemm_into(
            &mut dst,
            false,
            MatRef::new(&short, 2, 3),
            MatRef::new(&short, 3, 2),
            false,
        );
    }
}
