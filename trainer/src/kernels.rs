//! Fast CPU training kernels as candle custom ops.
//!
//! candle 0.11's conv2d backward runs grad-weight as another (badly parallel) conv and
//! grad-input through conv_transpose2d, and computes grad-input even for the data input;
//! its strided bias sums and its tensor-op Adam cost more than the convolutions of
//! PyTorch. These ops instead split the batch into one chunk per rayon thread, run one
//! `gemm` per sample on an im2col buffer, fuse bias and activation into the layer, skip
//! grad-input when the input is not tracked, and update Adam in place in one loop per
//! parameter.

use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{
    bail, CpuStorage, CustomOp2, CustomOp3, Device, InplaceOp2, Layout, Result, Shape, Storage,
    StorageRef, Tensor, Var,
};
use rayon::prelude::*;
use vizdoom_sys::matmul::{gemm_into, MatRef};

/// Elementwise activation fused into a layer's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Identity,
    Relu,
    Sigmoid,
}

impl Activation {
    fn apply(self, xs: &mut [f32]) {
        match self {
            Activation::Identity => {}
            Activation::Relu => xs.iter_mut().for_each(|x| *x = x.max(0.0)),
            Activation::Sigmoid => xs.iter_mut().for_each(|x| *x = 1.0 / (1.0 + (-*x).exp())),
        }
    }

    /// `dst = act(src + bias)`.
    fn apply_biased(self, dst: &mut [f32], src: &[f32], bias: f32) {
        let it = dst.iter_mut().zip(src);
        match self {
            Activation::Identity => it.for_each(|(d, &s)| *d = s + bias),
            Activation::Relu => it.for_each(|(d, &s)| *d = (s + bias).max(0.0)),
            Activation::Sigmoid => it.for_each(|(d, &s)| *d = 1.0 / (1.0 + (-(s + bias)).exp())),
        }
    }

    /// Gradient with respect to the pre-activation, from the activation's output `ys`
    /// (so the pre-activation need not be kept).
    fn backward(self, ys: &[f32], grads: &[f32], out: &mut [f32]) {
        let it = out.iter_mut().zip(ys).zip(grads);
        match self {
            Activation::Identity => out.copy_from_slice(grads),
            Activation::Relu => it.for_each(|((o, &y), &g)| *o = if y > 0.0 { g } else { 0.0 }),
            Activation::Sigmoid => it.for_each(|((o, &y), &g)| *o = g * y * (1.0 - y)),
        }
    }
}

/// Read access to a contiguous f32 CPU tensor.
struct F32Ref<'a> {
    guard: StorageRef<'a>,
    start: usize,
    end: usize,
}

impl<'a> F32Ref<'a> {
    fn new(t: &'a Tensor) -> Result<Self> {
        let (guard, layout) = t.storage_and_layout();
        let Some((start, end)) = layout.contiguous_offsets() else {
            bail!("kernel input must be contiguous")
        };
        if !matches!(&*guard, Storage::Cpu(CpuStorage::F32(_))) {
            bail!("kernels run on f32 CPU tensors only, got {:?}", t.dtype())
        }
        Ok(Self { guard, start, end })
    }

    fn slice(&self) -> &[f32] {
        match &*self.guard {
            Storage::Cpu(CpuStorage::F32(v)) => &v[self.start..self.end],
            _ => unreachable!("checked in F32Ref::new"),
        }
    }
}

fn cpu_f32<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        bail!("kernels run on f32 tensors only")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => bail!("kernel input must be contiguous"),
    }
}

fn cpu_tensor(data: Vec<f32>, shape: &[usize]) -> Result<Tensor> {
    Tensor::from_vec(data, shape, &Device::Cpu)
}

/// Samples per rayon task: a few tasks per thread, so a thread that falls behind (other
/// work on the machine) is balanced by stealing, in whole gemm groups.
fn chunk_len(n: usize, group: usize) -> usize {
    let tasks = 4 * rayon::current_num_threads().max(1);
    n.div_ceil(tasks).div_ceil(group).max(1) * group
}

/// Adds `src` into `dst` elementwise.
fn add_into(dst: &mut [f32], src: &[f32]) {
    dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
}

/// Stride and zero padding of a 2-D convolution (dilation 1, one group).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvParams {
    pub stride: usize,
    pub padding: usize,
}

/// Sizes of one convolution call.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    n: usize,
    c: usize,
    h: usize,
    w: usize,
    o: usize,
    kh: usize,
    kw: usize,
    stride: usize,
    pad: usize,
    ho: usize,
    wo: usize,
}

impl Geometry {
    fn new(x: &[usize], k: &[usize], p: ConvParams) -> Result<Self> {
        let (&[n, c, h, w], &[o, kc, kh, kw]) = (x, k) else {
            bail!("conv2d wants input [N,C,H,W] and kernel [O,C,KH,KW], got {x:?} and {k:?}")
        };
        if kc != c {
            bail!("conv2d: input has {c} channels, kernel expects {kc}")
        }
        if p.stride == 0 || h + 2 * p.padding < kh || w + 2 * p.padding < kw {
            bail!("conv2d: kernel {kh}x{kw} does not fit input {h}x{w} with {p:?}")
        }
        Ok(Self {
            n,
            c,
            h,
            w,
            o,
            kh,
            kw,
            stride: p.stride,
            pad: p.padding,
            ho: (h + 2 * p.padding - kh) / p.stride + 1,
            wo: (w + 2 * p.padding - kw) / p.stride + 1,
        })
    }

    fn in_len(&self) -> usize {
        self.c * self.h * self.w
    }
    fn out_hw(&self) -> usize {
        self.ho * self.wo
    }
    fn out_len(&self) -> usize {
        self.o * self.out_hw()
    }
    fn patch(&self) -> usize {
        self.c * self.kh * self.kw
    }
    /// A 1x1 stride-1 unpadded conv: the input already is its im2col matrix.
    fn pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.stride == 1 && self.pad == 0
    }

    /// Output positions `o` along one axis whose input index `o*stride + k - pad` lies in
    /// `0..len`.
    fn valid(&self, k: usize, len: usize, out_len: usize) -> std::ops::Range<usize> {
        let lo = self.pad.saturating_sub(k).div_ceil(self.stride);
        let hi = if len + self.pad > k {
            ((len + self.pad - k - 1) / self.stride + 1).min(out_len)
        } else {
            0
        };
        lo.min(hi)..hi
    }

    /// Calls `f(row, oy, src, ox_range)` for every (im2col row, output row) pair with valid
    /// positions: row = (c, ki, kj), and output position ox in the range reads input
    /// element `src + stride * (ox - ox_range.start)` of the sample.
    #[inline(always)]
    fn for_each_segment(&self, mut f: impl FnMut(usize, usize, usize, std::ops::Range<usize>)) {
        for c in 0..self.c {
            for ki in 0..self.kh {
                let oys = self.valid(ki, self.h, self.ho);
                for kj in 0..self.kw {
                    let oxs = self.valid(kj, self.w, self.wo);
                    if oxs.is_empty() {
                        continue;
                    }
                    let row = (c * self.kh + ki) * self.kw + kj;
                    let ix0 = oxs.start * self.stride + kj - self.pad;
                    for oy in oys.clone() {
                        let iy = oy * self.stride + ki - self.pad;
                        f(row, oy, (c * self.h + iy) * self.w + ix0, oxs.clone());
                    }
                }
            }
        }
    }

    /// Writes one sample's im2col matrix `[C*KH*KW, HO*WO]` into `col`, whose rows are `ld`
    /// apart (samples of a group sit side by side).
    fn im2col(&self, x: &[f32], col: &mut [f32], ld: usize) {
        match (self.pad, self.stride) {
            (0, 2) => self.im2col_strided::<2>(x, col, ld),
            (0, 4) => self.im2col_strided::<4>(x, col, ld),
            _ => self.im2col_any(x, col, ld),
        }
    }

    /// Unpadded stride-S im2col. Row kj = r + S*t of a patch reads `src[S*ox + kj]`, that
    /// is phase r of the input row shifted by t, so each input row is split once into its S
    /// phases (one contiguous, vectorisable pass) and every kernel column becomes a copy,
    /// instead of a scalar strided gather per kernel column.
    fn im2col_strided<const S: usize>(&self, x: &[f32], col: &mut [f32], ld: usize) {
        let (wo, w) = (self.wo, self.w);
        // Phases are read up to index wo - 1 + (kw - 1) / S.
        let nq = wo + (self.kw - 1) / S;
        let mut phases = vec![0f32; S * nq];
        for c in 0..self.c {
            for ki in 0..self.kh {
                for oy in 0..self.ho {
                    let src = &x[(c * self.h + oy * S + ki) * w..][..w];
                    let full = (w / S).min(nq);
                    for (q, chunk) in src[..full * S].chunks_exact(S).enumerate() {
                        for r in 0..S {
                            phases[r * nq + q] = chunk[r];
                        }
                    }
                    // The last phases can run past the row end; those slots are never read.
                    for q in full..nq {
                        for r in 0..S {
                            phases[r * nq + q] = src.get(q * S + r).copied().unwrap_or(0.0);
                        }
                    }
                    for kj in 0..self.kw {
                        let row = (c * self.kh + ki) * self.kw + kj;
                        let phase = &phases[(kj % S) * nq + kj / S..][..wo];
                        col[row * ld + oy * wo..][..wo].copy_from_slice(phase);
                    }
                }
            }
        }
    }

    fn im2col_any(&self, x: &[f32], col: &mut [f32], ld: usize) {
        let (hw, wo) = (self.out_hw(), self.wo);
        if self.pad > 0 {
            for row in 0..self.patch() {
                col[row * ld..][..hw].fill(0.0);
            }
        }
        match self.stride {
            1 => self.for_each_segment(|row, oy, src, oxs| {
                let dst = &mut col[row * ld + oy * wo..][oxs.clone()];
                dst.copy_from_slice(&x[src..src + oxs.len()]);
            }),
            s => self.for_each_segment(|row, oy, src, oxs| {
                let dst = &mut col[row * ld + oy * wo..][oxs];
                dst.iter_mut()
                    .zip(x[src..].iter().step_by(s))
                    .for_each(|(d, v)| *d = *v);
            }),
        }
    }

    /// Adds one sample's im2col-shaped gradient (rows `ld` apart) back into its input
    /// gradient.
    fn col2im(&self, col: &[f32], ld: usize, gx: &mut [f32]) {
        let (wo, s) = (self.wo, self.stride);
        self.for_each_segment(|row, oy, dst, oxs| {
            let src = &col[row * ld + oy * wo..][oxs];
            if s == 1 {
                add_into(&mut gx[dst..dst + src.len()], src);
            } else {
                gx[dst..]
                    .iter_mut()
                    .step_by(s)
                    .zip(src)
                    .for_each(|(g, v)| *g += v);
            }
        });
    }
}

/// `act(conv2d(x, w) + b)`: x `[N,C,H,W]`, w `[O,C,KH,KW]`, b `[O]`.
pub fn conv2d(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    p: ConvParams,
    act: Activation,
) -> Result<Tensor> {
    x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, Conv2d { p, act })
}

struct Conv2d {
    p: ConvParams,
    act: Activation,
}

/// Floats of im2col buffer per gemm: samples are grouped up to this, so that the weights
/// are packed once per group rather than per sample, while the buffer stays in L2.
const GROUP_FLOATS: usize = 1 << 18;

impl Geometry {
    /// Samples per gemm.
    fn group_len(&self) -> usize {
        if self.pointwise() {
            // The input is its own im2col matrix; grouping would need a copy.
            1
        } else {
            (GROUP_FLOATS / (self.patch() * self.out_hw())).clamp(1, 32)
        }
    }

    /// The im2col matrix `[C*KH*KW, len*HO*WO]` of `len` consecutive samples `xs`, side by
    /// side in `col` (or the input itself for a pointwise conv, where `len` is 1).
    fn im2col_group<'a>(&self, xs: &'a [f32], col: &'a mut [f32], len: usize) -> MatRef<'a> {
        let (hw, in_len) = (self.out_hw(), self.in_len());
        let ld = len * hw;
        let data: &[f32] = if self.pointwise() {
            xs
        } else {
            for j in 0..len {
                self.im2col(&xs[j * in_len..][..in_len], &mut col[j * hw..], ld);
            }
            col
        };
        MatRef::new(data, self.patch(), ld)
    }
}

impl Conv2d {
    fn forward(&self, g: &Geometry, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let group = g.group_len();
        let (hw, out_len, in_len) = (g.out_hw(), g.out_len(), g.in_len());
        let chunk = chunk_len(g.n, group);
        let mut out = vec![0f32; g.n * out_len];
        out.par_chunks_mut(chunk * out_len)
            .enumerate()
            .for_each(|(ci, out_c)| {
                let col_len = if g.pointwise() {
                    0
                } else {
                    g.patch() * group * hw
                };
                let mut col = vec![0f32; col_len];
                let mut tmp = vec![0f32; g.o * group * hw];
                let first = ci * chunk;
                let count = out_c.len() / out_len;
                for start in (0..count).step_by(group) {
                    let len = group.min(count - start);
                    let ld = len * hw;
                    let xs = &x[(first + start) * in_len..][..len * in_len];
                    let cm = g.im2col_group(xs, &mut col, len);
                    gemm_into(&mut tmp, false, MatRef::new(w, g.o, g.patch()), cm, false);
                    for j in 0..len {
                        let out_n = &mut out_c[(start + j) * out_len..][..out_len];
                        for (o, dst) in out_n.chunks_mut(hw).enumerate() {
                            self.act
                                .apply_biased(dst, &tmp[o * ld + j * hw..][..hw], b[o]);
                        }
                    }
                }
            });
        out
    }

    /// Returns (grad x if wanted, grad w, grad b).
    fn backward(
        &self,
        g: &Geometry,
        x: &[f32],
        w: &[f32],
        res: &[f32],
        grad: &[f32],
        want_gx: bool,
    ) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
        let group = g.group_len();
        let (hw, out_len, in_len) = (g.out_hw(), g.out_len(), g.in_len());
        let chunk = chunk_len(g.n, group);
        let mut gx = vec![0f32; if want_gx { g.n * in_len } else { 0 }];
        let tasks: Vec<(usize, &mut [f32])> = if want_gx {
            gx.chunks_mut(chunk * in_len).enumerate().collect()
        } else {
            (0..g.n.div_ceil(chunk))
                .map(|ci| (ci, &mut [][..]))
                .collect()
        };
        let partials: Vec<(Vec<f32>, Vec<f32>)> = tasks
            .into_par_iter()
            .map(|(ci, gx_c)| {
                let mut gw = vec![0f32; g.o * g.patch()];
                let mut gb = vec![0f32; g.o];
                let mut gpre = vec![0f32; g.o * group * hw];
                let col_len = if g.pointwise() {
                    0
                } else {
                    g.patch() * group * hw
                };
                let mut col = vec![0f32; col_len];
                let mut gcol = vec![0f32; if want_gx { col_len } else { 0 }];
                let first = ci * chunk;
                let count = chunk.min(g.n - first);
                for start in (0..count).step_by(group) {
                    let len = group.min(count - start);
                    let ld = len * hw;
                    for j in 0..len {
                        let at = (first + start + j) * out_len;
                        for o in 0..g.o {
                            let (ys, gs) = (&res[at + o * hw..][..hw], &grad[at + o * hw..][..hw]);
                            let dst = &mut gpre[o * ld + j * hw..][..hw];
                            self.act.backward(ys, gs, dst);
                            gb[o] += dst.iter().sum::<f32>();
                        }
                    }
                    let xs = &x[(first + start) * in_len..][..len * in_len];
                    let cm = g.im2col_group(xs, &mut col, len);
                    let gm = MatRef::new(&gpre[..g.o * ld], g.o, ld);
                    gemm_into(&mut gw, true, gm, cm.t(), false);
                    if want_gx {
                        let gx_g = &mut gx_c[start * in_len..][..len * in_len];
                        let wt = MatRef::new(w, g.o, g.patch()).t();
                        if g.pointwise() {
                            gemm_into(gx_g, false, wt, gm, false);
                        } else {
                            gemm_into(&mut gcol, false, wt, gm, false);
                            for j in 0..len {
                                g.col2im(&gcol[j * hw..], ld, &mut gx_g[j * in_len..][..in_len]);
                            }
                        }
                    }
                }
                (gw, gb)
            })
            .collect();
        let mut parts = partials.into_iter();
        let (mut gw, mut gb) = parts.next().expect("at least one chunk");
        for (pw, pb) in parts {
            add_into(&mut gw, &pw);
            add_into(&mut gb, &pb);
        }
        (want_gx.then_some(gx), gw, gb)
    }
}

impl CustomOp3 for Conv2d {
    fn name(&self) -> &'static str {
        "d2ah-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = Geometry::new(l1.dims(), l2.dims(), self.p)?;
        if l3.dims() != [g.o] {
            bail!(
                "conv2d: bias {:?} does not match {} output channels",
                l3.dims(),
                g.o
            )
        }
        let out = self.forward(&g, cpu_f32(s1, l1)?, cpu_f32(s2, l2)?, cpu_f32(s3, l3)?);
        Ok((CpuStorage::F32(out), Shape::from((g.n, g.o, g.ho, g.wo))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = Geometry::new(x.dims(), w.dims(), self.p)?;
        let grad = grad.contiguous()?;
        let (xr, wr, rr, gr) = (
            F32Ref::new(x)?,
            F32Ref::new(w)?,
            F32Ref::new(res)?,
            F32Ref::new(&grad)?,
        );
        let (gx, gw, gb) = self.backward(
            &g,
            xr.slice(),
            wr.slice(),
            rr.slice(),
            gr.slice(),
            x.track_op(),
        );
        let gx = gx.map(|v| cpu_tensor(v, x.dims())).transpose()?;
        Ok((
            gx,
            Some(cpu_tensor(gw, w.dims())?),
            Some(cpu_tensor(gb, &[g.o])?),
        ))
    }
}

/// `act(x wᵀ + b)`: x `[N,IN]`, w `[OUT,IN]`, b `[OUT]`.
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor, act: Activation) -> Result<Tensor> {
    x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, Linear { act })
}

struct Linear {
    act: Activation,
}

fn linear_dims(x: &[usize], w: &[usize]) -> Result<(usize, usize, usize)> {
    match (x, w) {
        (&[n, i], &[o, wi]) if i == wi => Ok((n, i, o)),
        _ => bail!("linear wants x [N,IN] and w [OUT,IN], got {x:?} and {w:?}"),
    }
}

/// Batches up to this many rows (acting: one row per env) run the dense product as dot
/// products over W's rows: gemm first packs all of W (3840x512 floats for the screen
/// layer), which costs more than the product itself at these sizes.
const DOT_ROWS: usize = 8;
/// Output units per rayon task in [`linear_by_dots`].
const DOT_UNITS_PER_TASK: usize = 32;

/// `x · y` with 16 independent partial sums, which the compiler keeps in vector registers.
fn dot(x: &[f32], y: &[f32]) -> f32 {
    let (xs, ys) = (x.chunks_exact(16), y.chunks_exact(16));
    let tail: f32 = xs
        .remainder()
        .iter()
        .zip(ys.remainder())
        .map(|(a, b)| a * b)
        .sum();
    let mut acc = [0f32; 16];
    for (a, b) in xs.zip(ys) {
        for k in 0..16 {
            acc[k] += a[k] * b[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `x W^T + b` for `x` `[n, i]`, `W` `[o, i]`: each unit's weights are read once for all rows.
fn linear_by_dots(x: &[f32], w: &[f32], b: &[f32], n: usize, i: usize, o: usize) -> Vec<f32> {
    // Unit-major while computing (each task owns whole units), row-major at the end.
    let mut by_unit = vec![0f32; o * n];
    by_unit
        .par_chunks_mut(DOT_UNITS_PER_TASK * n)
        .enumerate()
        .for_each(|(task, chunk)| {
            for (k, unit) in chunk.chunks_mut(n).enumerate() {
                let j = task * DOT_UNITS_PER_TASK + k;
                let weights = &w[j * i..(j + 1) * i];
                for (r, value) in unit.iter_mut().enumerate() {
                    *value = b[j] + dot(&x[r * i..(r + 1) * i], weights);
                }
            }
        });
    let mut out = vec![0f32; n * o];
    for (j, unit) in by_unit.chunks(n).enumerate() {
        for (r, value) in unit.iter().enumerate() {
            out[r * o + j] = *value;
        }
    }
    out
}

impl CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        "d2ah-linear"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (n, i, o) = linear_dims(l1.dims(), l2.dims())?;
        if l3.dims() != [o] {
            bail!("linear: bias {:?} does not match {o} outputs", l3.dims())
        }
        let (x, w, b) = (cpu_f32(s1, l1)?, cpu_f32(s2, l2)?, cpu_f32(s3, l3)?);
        let mut out = if n <= DOT_ROWS {
            linear_by_dots(x, w, b, n, i, o)
        } else {
            let mut out = Vec::with_capacity(n * o);
            (0..n).for_each(|_| out.extend_from_slice(b));
            gemm_into(
                &mut out,
                true,
                MatRef::new(x, n, i),
                MatRef::new(w, o, i).t(),
                true,
            );
            out
        };
        self.act.apply(&mut out);
        Ok((CpuStorage::F32(out), Shape::from((n, o))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, i, o) = linear_dims(x.dims(), w.dims())?;
        let grad = grad.contiguous()?;
        let (xr, wr, rr, gr) = (
            F32Ref::new(x)?,
            F32Ref::new(w)?,
            F32Ref::new(res)?,
            F32Ref::new(&grad)?,
        );
        let mut gpre = vec![0f32; n * o];
        self.act.backward(rr.slice(), gr.slice(), &mut gpre);
        let mut gb = vec![0f32; o];
        // Rows are contiguous: sum them as vectors rather than striding down columns.
        gpre.chunks(o).for_each(|row| add_into(&mut gb, row));
        let gm = MatRef::new(&gpre, n, o);
        let mut gw = vec![0f32; o * i];
        gemm_into(&mut gw, false, gm.t(), MatRef::new(xr.slice(), n, i), true);
        let gx = if x.track_op() {
            let mut gx = vec![0f32; n * i];
            gemm_into(&mut gx, false, gm, MatRef::new(wr.slice(), o, i), true);
            Some(cpu_tensor(gx, &[n, i])?)
        } else {
            None
        };
        Ok((
            gx,
            Some(cpu_tensor(gw, &[o, i])?),
            Some(cpu_tensor(gb, &[o])?),
        ))
    }
}

/// `(1 + m) ⊙ f` with the one-channel mask broadcast over f's channels (paper IV-B):
/// f `[N,C,H,W]`, m `[N,1,H,W]`.
pub fn mask_gate(f: &Tensor, m: &Tensor) -> Result<Tensor> {
    f.contiguous()?.apply_op2(&m.contiguous()?, MaskGate)
}

struct MaskGate;

fn gate_dims(f: &[usize], m: &[usize]) -> Result<(usize, usize, usize)> {
    match (f, m) {
        (&[n, c, h, w], &[mn, 1, mh, mw]) if (mn, mh, mw) == (n, h, w) => Ok((n, c, h * w)),
        _ => bail!("mask_gate wants f [N,C,H,W] and m [N,1,H,W], got {f:?} and {m:?}"),
    }
}

impl CustomOp2 for MaskGate {
    fn name(&self) -> &'static str {
        "d2ah-mask-gate"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (_, c, s) = gate_dims(l1.dims(), l2.dims())?;
        let (f, m) = (cpu_f32(s1, l1)?, cpu_f32(s2, l2)?);
        let mut out = f.to_vec();
        for (out_n, m_n) in out.chunks_mut(c * s).zip(m.chunks(s)) {
            for row in out_n.chunks_mut(s) {
                row.iter_mut().zip(m_n).for_each(|(o, &mv)| *o *= 1.0 + mv);
            }
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        f: &Tensor,
        m: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (n, c, s) = gate_dims(f.dims(), m.dims())?;
        let grad = grad.contiguous()?;
        let (fr, mr, gr) = (F32Ref::new(f)?, F32Ref::new(m)?, F32Ref::new(&grad)?);
        let (fs, ms, gs) = (fr.slice(), mr.slice(), gr.slice());
        let mut gf = gs.to_vec();
        let mut gm = vec![0f32; n * s];
        for i in 0..n {
            let (m_n, gm_n) = (&ms[i * s..][..s], &mut gm[i * s..][..s]);
            for ch in 0..c {
                let at = (i * c + ch) * s;
                let (f_r, gf_r) = (&fs[at..at + s], &mut gf[at..at + s]);
                for k in 0..s {
                    gm_n[k] += gf_r[k] * f_r[k];
                    gf_r[k] *= 1.0 + m_n[k];
                }
            }
        }
        Ok((
            Some(cpu_tensor(gf, f.dims())?),
            Some(cpu_tensor(gm, m.dims())?),
        ))
    }
}

/// Hyper-parameters of [`Adam`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Rescale all gradients together when their global L2 norm exceeds this.
    pub max_grad_norm: Option<f64>,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            max_grad_norm: None,
        }
    }
}

/// Adam whose step updates every parameter and its moments in place, one fused loop
/// per parameter, instead of a dozen tensor ops (and allocations) per parameter.
pub struct Adam {
    vars: Vec<Var>,
    moments: Vec<(Vec<f32>, Vec<f32>)>,
    steps: u64,
    config: AdamConfig,
}

impl Adam {
    pub fn new(vars: Vec<Var>, config: AdamConfig) -> Result<Self> {
        for v in &vars {
            F32Ref::new(v.as_tensor())?;
        }
        let moments = vars
            .iter()
            .map(|v| (vec![0f32; v.elem_count()], vec![0f32; v.elem_count()]))
            .collect();
        Ok(Self {
            vars,
            moments,
            steps: 0,
            config,
        })
    }

    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    /// Writes the moments and the step count (safetensors: `m.<i>`, `v.<i>` per variable in
    /// order, `steps`), so a resumed run continues with the optimizer it stopped with.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let dev = &candle_core::Device::Cpu;
        let mut tensors = std::collections::HashMap::new();
        for (i, (m, v)) in self.moments.iter().enumerate() {
            tensors.insert(format!("m.{i}"), Tensor::from_slice(m, m.len(), dev)?);
            tensors.insert(format!("v.{i}"), Tensor::from_slice(v, v.len(), dev)?);
        }
        tensors.insert(
            "steps".to_string(),
            Tensor::from_slice(&[self.steps as f64], 1, dev)?,
        );
        candle_core::safetensors::save(&tensors, path)
    }

    /// Reads what [`Adam::save`] wrote; every moment must match its variable's size, and
    /// nothing changes unless all of them do.
    pub fn load(&mut self, path: &std::path::Path) -> Result<()> {
        let mut t = candle_core::safetensors::load(path, &candle_core::Device::Cpu)?;
        let mut take = |name: String, len: usize| -> Result<Vec<f32>> {
            let tensor = t.remove(&name).ok_or_else(|| {
                candle_core::Error::Msg(format!("{}: no `{name}`", path.display()))
            })?;
            if tensor.elem_count() != len {
                candle_core::bail!(
                    "{}: `{name}` has {} values, the variable {len}",
                    path.display(),
                    tensor.elem_count()
                );
            }
            tensor.to_vec1::<f32>()
        };
        let mut moments = Vec::with_capacity(self.vars.len());
        for (i, var) in self.vars.iter().enumerate() {
            let n = var.elem_count();
            moments.push((take(format!("m.{i}"), n)?, take(format!("v.{i}"), n)?));
        }
        let steps = t
            .remove("steps")
            .ok_or_else(|| candle_core::Error::Msg(format!("{}: no `steps`", path.display())))?
            .to_vec1::<f64>()?;
        self.moments = moments;
        self.steps = steps.first().copied().unwrap_or(0.0) as u64;
        Ok(())
    }

    /// Applies one step from `grads` (variables without a gradient stay as they are) and
    /// returns the global gradient norm before any clipping.
    pub fn step(&mut self, grads: &GradStore) -> Result<f64> {
        let grads: Vec<Option<Tensor>> = self
            .vars
            .iter()
            .map(|v| grads.get(v.as_tensor()).map(|g| g.contiguous()).transpose())
            .collect::<Result<_>>()?;
        let mut sq = 0f64;
        for g in grads.iter().flatten() {
            let r = F32Ref::new(g)?;
            sq += r
                .slice()
                .par_chunks(1 << 16)
                .map(|c| c.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>())
                .sum::<f64>();
        }
        let norm = sq.sqrt();
        let scale = match self.config.max_grad_norm {
            Some(max) if norm > max => (max / (norm + 1e-6)) as f32,
            _ => 1.0,
        };
        self.steps += 1;
        let c = &self.config;
        let t = i32::try_from(self.steps).unwrap_or(i32::MAX);
        let update = AdamUpdate {
            moments: RefCell::new(None),
            k: AdamScalars {
                beta1: c.beta1 as f32,
                beta2: c.beta2 as f32,
                scale_m: (1.0 / (1.0 - c.beta1.powi(t))) as f32,
                scale_v: (1.0 / (1.0 - c.beta2.powi(t))) as f32,
                lr: c.lr as f32,
                eps: c.eps as f32,
                grad_scale: scale,
            },
        };
        for ((var, g), (m, v)) in self.vars.iter().zip(&grads).zip(&mut self.moments) {
            if let Some(g) = g {
                *update.moments.borrow_mut() = Some((m, v));
                var.as_tensor().inplace_op2(g, &update)?;
            }
        }
        Ok(norm)
    }
}

struct AdamUpdate<'a> {
    /// The current parameter's moments; an in-place op only gets `&self`.
    #[allow(clippy::type_complexity)]
    moments: RefCell<Option<(&'a mut Vec<f32>, &'a mut Vec<f32>)>>,
    k: AdamScalars,
}

#[derive(Clone, Copy)]
struct AdamScalars {
    beta1: f32,
    beta2: f32,
    scale_m: f32,
    scale_v: f32,
    lr: f32,
    eps: f32,
    grad_scale: f32,
}

impl InplaceOp2 for AdamUpdate<'_> {
    fn name(&self) -> &'static str {
        "d2ah-adam"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<()> {
        let g = cpu_f32(s2, l2)?;
        let (CpuStorage::F32(p), Some((a, b))) = (s1, l1.contiguous_offsets()) else {
            bail!("adam: parameter must be a contiguous f32 tensor")
        };
        let p = &mut p[a..b];
        let mut moments = self.moments.borrow_mut();
        let Some((m, v)) = moments.as_mut() else {
            bail!("adam: moments not set")
        };
        if g.len() != p.len() || m.len() != p.len() {
            bail!(
                "adam: gradient has {} elements, parameter {}",
                g.len(),
                p.len()
            )
        }
        const CHUNK: usize = 1 << 14;
        let k = self.k;
        p.par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .for_each(|(((p, g), m), v)| {
                for i in 0..p.len() {
                    let gi = g[i] * k.grad_scale;
                    m[i] = m[i] * k.beta1 + gi * (1.0 - k.beta1);
                    v[i] = v[i] * k.beta2 + gi * gi * (1.0 - k.beta2);
                    let (m_hat, v_hat) = (m[i] * k.scale_m, v[i] * k.scale_v);
                    p[i] -= m_hat / (v_hat.sqrt() + k.eps) * k.lr;
                }
            });
        Ok(())
    }
}

/// The same layers from candle's stock ops: the speed baseline and the tests' reference.
pub mod stock {
    use super::{Activation, ConvParams};
    use candle_core::{Result, Tensor};

    fn activate(x: Tensor, act: Activation) -> Result<Tensor> {
        match act {
            Activation::Identity => Ok(x),
            Activation::Relu => x.relu(),
            Activation::Sigmoid => candle_nn::ops::sigmoid(&x),
        }
    }

    pub fn conv2d(
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        p: ConvParams,
        act: Activation,
    ) -> Result<Tensor> {
        let y = x.conv2d(w, p.padding, p.stride, 1, 1)?;
        activate(y.broadcast_add(&b.reshape((1, (), 1, 1))?)?, act)
    }

    pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor, act: Activation) -> Result<Tensor> {
        activate(x.matmul(&w.t()?)?.broadcast_add(b)?, act)
    }

    pub fn mask_gate(f: &Tensor, m: &Tensor) -> Result<Tensor> {
        f.broadcast_mul(&(m + 1.0)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::Optimizer;
    use d2ah_agent::rng::SplitMix64;

    type Op<'a> = &'a dyn Fn(&[Tensor]) -> Result<Tensor>;

    fn rand_tensor(rng: &mut SplitMix64, shape: &[usize], bound: f32) -> Tensor {
        let n = shape.iter().product();
        cpu_tensor(rng.fill_symmetric(n, bound), shape).unwrap()
    }

    /// Largest absolute difference, relative to the reference's largest magnitude (or 1).
    fn rel_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let scale = b.iter().fold(1f32, |m, x| m.max(x.abs()));
        let diff = a
            .iter()
            .zip(&b)
            .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        diff / scale
    }

    fn vars(ts: &[Tensor]) -> Vec<Var> {
        ts.iter().map(|t| Var::from_tensor(t).unwrap()).collect()
    }

    /// Gradients of sum(r ⊙ op(inputs)) for every input, from `op` run on fresh Vars.
    fn grads_of(op: Op, inputs: &[Tensor], r: &Tensor) -> (Tensor, Vec<Tensor>) {
        let vs = vars(inputs);
        let ts: Vec<Tensor> = vs.iter().map(|v| v.as_tensor().clone()).collect();
        let out = op(&ts).unwrap();
        let grads = (&out * r).unwrap().sum_all().unwrap().backward().unwrap();
        let gs = ts.iter().map(|t| grads.get(t).unwrap().clone()).collect();
        (out, gs)
    }

    fn loss_f64(op: Op, inputs: &[Tensor], r: &[f32]) -> f64 {
        let out = op(inputs)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        out.iter()
            .zip(r)
            .map(|(&o, &w)| f64::from(o) * f64::from(w))
            .sum()
    }

    /// Checks `op`'s analytic gradients against central differences at a few coordinates
    /// of every input. `pre` gives the pre-activation: coordinates whose ±eps step moves a
    /// ReLU across its kink are skipped, as the difference quotient is meaningless there.
    fn fd_check(op: Op, pre: Option<Op>, inputs: &[Tensor], seed: u64) {
        // Smaller steps near ReLU kinks: fewer coordinates cross one.
        let eps = if pre.is_some() { 1e-3f32 } else { 1e-2 };
        let mut rng = SplitMix64::new(seed);
        let out = op(inputs).unwrap();
        let r = rand_tensor(&mut rng, out.dims(), 1.0);
        let rv = r.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let (_, grads) = grads_of(op, inputs, &r);
        let (mut checked, mut skipped) = (0, 0);
        for (i, input) in inputs.iter().enumerate() {
            let base = input.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let g = grads[i].flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for _ in 0..8 {
                let k = rng.below(base.len());
                let at = |d: f32| {
                    let mut v = base.clone();
                    v[k] += d;
                    let mut ts = inputs.to_vec();
                    ts[i] = cpu_tensor(v, input.dims()).unwrap();
                    ts
                };
                let (plus, minus) = (at(eps), at(-eps));
                if let Some(pre) = pre {
                    let sign = |ts: &[Tensor]| {
                        let v = pre(ts)
                            .unwrap()
                            .flatten_all()
                            .unwrap()
                            .to_vec1::<f32>()
                            .unwrap();
                        v.iter().map(|&x| x > 0.0).collect::<Vec<_>>()
                    };
                    if sign(&plus) != sign(&minus) {
                        skipped += 1;
                        continue;
                    }
                }
                let fd =
                    (loss_f64(op, &plus, &rv) - loss_f64(op, &minus, &rv)) / (2.0 * f64::from(eps));
                let an = f64::from(g[k]);
                assert!(
                    (fd - an).abs() <= 1e-2 * an.abs().max(1.0),
                    "input {i} coord {k}: finite difference {fd} vs analytic {an}"
                );
                checked += 1;
            }
        }
        assert!(
            checked >= 2 * skipped,
            "too many kinks: {checked} checked, {skipped} skipped"
        );
    }

    type Geom = ([usize; 4], [usize; 4], ConvParams);
    /// Input shape, weight shape, stride and padding of one test convolution.
    const fn geom(xs: [usize; 4], ws: [usize; 4], stride: usize, padding: usize) -> Geom {
        (xs, ws, ConvParams { stride, padding })
    }
    /// Strided cases leave trailing input rows and columns unused, in the same number along
    /// both axes: candle 0.11's conv2d backward takes the width's output padding from the
    /// height and fails otherwise.
    const GEOMETRIES: [Geom; 7] = [
        // Gemm groups of several samples, with a partial last group.
        geom([11, 8, 30, 30], [5, 8, 3, 3], 1, 1),
        geom([2, 3, 20, 28], [4, 3, 8, 8], 4, 0),
        geom([3, 4, 9, 13], [5, 4, 4, 4], 2, 0),
        geom([2, 5, 7, 8], [3, 5, 3, 3], 1, 0),
        geom([2, 5, 5, 6], [4, 5, 3, 3], 1, 1),
        geom([3, 2, 6, 8], [3, 2, 3, 3], 2, 1),
        geom([2, 6, 5, 6], [1, 6, 1, 1], 1, 0),
    ];
    /// Unequal unused margins, which only the finite differences can check.
    const UNEVEN: Geom = geom([2, 3, 9, 12], [2, 3, 4, 4], 2, 0);
    const ACTS: [Activation; 3] = [Activation::Identity, Activation::Relu, Activation::Sigmoid];

    /// A layer's input x, weights w and one bias per output (w's first axis), the weights
    /// and biases within ±`bound`.
    fn layer_inputs(seed: u64, xs: &[usize], ws: &[usize], bound: f32) -> Vec<Tensor> {
        let mut rng = SplitMix64::new(seed);
        vec![
            rand_tensor(&mut rng, xs, 1.0),
            rand_tensor(&mut rng, ws, bound),
            rand_tensor(&mut rng, &[ws[0]], bound),
        ]
    }

    fn conv_inputs(seed: u64, xs: &[usize], ws: &[usize]) -> Vec<Tensor> {
        layer_inputs(seed, xs, ws, 0.5)
    }

    /// Asserts that `ours` agrees with candle's `reference` on the output (within
    /// `forward_tol`) and on every input's gradient of sum(r ⊙ output).
    fn assert_matches_reference(
        ours: Op,
        reference: Op,
        inputs: &[Tensor],
        r: &Tensor,
        forward_tol: f32,
        what: &str,
    ) {
        let (o1, g1) = grads_of(ours, inputs, r);
        let (o2, g2) = grads_of(reference, inputs, r);
        let d = rel_diff(&o1, &o2);
        assert!(d < forward_tol, "{what} forward: {d}");
        for (k, (a, b)) in g1.iter().zip(&g2).enumerate() {
            let d = rel_diff(a, b);
            assert!(d < 1e-5, "{what} grad {k}: {d}");
        }
    }

    #[test]
    fn conv_forward_and_grads_match_candle() {
        for (gi, (xs, ws, p)) in GEOMETRIES.iter().enumerate() {
            for act in ACTS {
                let inputs = conv_inputs(gi as u64, xs, ws);
                let ours = |t: &[Tensor]| conv2d(&t[0], &t[1], &t[2], *p, act);
                let theirs = |t: &[Tensor]| stock::conv2d(&t[0], &t[1], &t[2], *p, act);
                let out = ours(&inputs).unwrap();
                let r = rand_tensor(&mut SplitMix64::new(99), out.dims(), 1.0);
                let what = format!("geometry {gi} {act:?}");
                assert_matches_reference(&ours, &theirs, &inputs, &r, 1e-5, &what);
            }
        }
    }

    #[test]
    fn conv_finite_differences() {
        // The large first geometry has too many ReLU kinks within a step of any weight.
        for (gi, (xs, ws, p)) in GEOMETRIES[1..].iter().chain([&UNEVEN]).enumerate() {
            for act in ACTS {
                let inputs = conv_inputs(10 + gi as u64, xs, ws);
                let op = |t: &[Tensor]| conv2d(&t[0], &t[1], &t[2], *p, act);
                let pre = |t: &[Tensor]| conv2d(&t[0], &t[1], &t[2], *p, Activation::Identity);
                let kink: Option<Op> = (act == Activation::Relu).then_some(&pre);
                fd_check(&op, kink, &inputs, gi as u64);
            }
        }
    }

    #[test]
    fn conv_skips_grad_of_untracked_input_only() {
        let (xs, ws, p) = GEOMETRIES[0];
        let inputs = conv_inputs(5, &xs, &ws);
        let (w, b) = (
            Var::from_tensor(&inputs[1]).unwrap(),
            Var::from_tensor(&inputs[2]).unwrap(),
        );
        let x = &inputs[0];
        let out = conv2d(x, w.as_tensor(), b.as_tensor(), p, Activation::Relu).unwrap();
        let grads = out.sum_all().unwrap().backward().unwrap();
        assert!(grads.get(x).is_none());
        let reference = |t: &[Tensor]| stock::conv2d(&t[0], &t[1], &t[2], p, Activation::Relu);
        let r = out.ones_like().unwrap();
        let (_, g) = grads_of(&reference, &inputs, &r);
        assert!(rel_diff(grads.get(w.as_tensor()).unwrap(), &g[1]) < 1e-5);
        assert!(rel_diff(grads.get(b.as_tensor()).unwrap(), &g[2]) < 1e-5);
    }

    #[test]
    fn linear_matches_candle_and_finite_differences() {
        // Up to 8 rows run as dot products (2 x 70 x 40: several tasks, a 16-lane tail), more through gemm.
        for (k, &(n, i, o)) in [(5, 7, 3), (33, 70, 40), (1, 4, 9), (2, 70, 40)]
            .iter()
            .enumerate()
        {
            for act in ACTS {
                let inputs = layer_inputs(k as u64, &[n, i], &[o, i], 0.3);
                let ours = |t: &[Tensor]| linear(&t[0], &t[1], &t[2], act);
                let theirs = |t: &[Tensor]| stock::linear(&t[0], &t[1], &t[2], act);
                let r = rand_tensor(&mut SplitMix64::new(7), &[n, o], 1.0);
                let what = format!("linear {k} {act:?}");
                assert_matches_reference(&ours, &theirs, &inputs, &r, 1e-5, &what);
                let pre = |t: &[Tensor]| linear(&t[0], &t[1], &t[2], Activation::Identity);
                let kink: Option<Op> = (act == Activation::Relu).then_some(&pre);
                fd_check(&ours, kink, &inputs, k as u64);
            }
        }
    }

    #[test]
    fn mask_gate_matches_candle_and_finite_differences() {
        let mut rng = SplitMix64::new(3);
        let f = rand_tensor(&mut rng, &[3, 4, 5, 6], 1.0);
        let m = (rand_tensor(&mut rng, &[3, 1, 5, 6], 0.5) + 0.5).unwrap();
        let inputs = vec![f, m];
        let ours = |t: &[Tensor]| mask_gate(&t[0], &t[1]);
        let theirs = |t: &[Tensor]| stock::mask_gate(&t[0], &t[1]);
        let r = rand_tensor(&mut rng, &[3, 4, 5, 6], 1.0);
        assert_matches_reference(&ours, &theirs, &inputs, &r, 1e-6, "mask gate");
        fd_check(&ours, None, &inputs, 4);
    }

    /// Runs `steps` optimiser steps on the loss sum(r ⊙ p²) + sum(p) with both optimisers.
    fn adam_pair(config: AdamConfig, steps: usize) -> (Vec<Tensor>, Vec<Tensor>) {
        let mut rng = SplitMix64::new(11);
        // One parameter larger than a parallel chunk, to cover the chunked loop.
        let shapes: [&[usize]; 3] = [&[40_000], &[7, 3], &[5]];
        let init: Vec<Tensor> = shapes
            .iter()
            .map(|s| rand_tensor(&mut rng, s, 1.0))
            .collect();
        let rs: Vec<Tensor> = shapes
            .iter()
            .map(|s| rand_tensor(&mut rng, s, 2.0))
            .collect();
        let loss = |vs: &[Var], scale: f64| {
            let mut total = Tensor::zeros((), candle_core::DType::F32, &Device::Cpu).unwrap();
            for (v, r) in vs.iter().zip(&rs) {
                let t = v.as_tensor();
                let l = ((t.sqr().unwrap() * r).unwrap().sum_all().unwrap() + t.sum_all().unwrap())
                    .unwrap();
                total = (total + l).unwrap();
            }
            (total * scale).unwrap()
        };
        let (ours_v, theirs_v) = (vars(&init), vars(&init));
        let mut ours = Adam::new(ours_v.clone(), config).unwrap();
        let params = candle_nn::ParamsAdamW {
            lr: config.lr,
            beta1: config.beta1,
            beta2: config.beta2,
            eps: config.eps,
            weight_decay: 0.0,
        };
        let mut theirs = candle_nn::AdamW::new(theirs_v.clone(), params).unwrap();
        for _ in 0..steps {
            let norm = ours.step(&loss(&ours_v, 1.0).backward().unwrap()).unwrap();
            // Clipping is a uniform rescale: feed candle the rescaled loss.
            let scale = match config.max_grad_norm {
                Some(max) if norm > max => max / (norm + 1e-6),
                _ => 1.0,
            };
            theirs
                .step(&loss(&theirs_v, scale).backward().unwrap())
                .unwrap();
        }
        let get = |vs: &[Var]| vs.iter().map(|v| v.as_tensor().clone()).collect();
        (get(&ours_v), get(&theirs_v))
    }

    #[test]
    fn adam_matches_candle_adamw_without_decay() {
        for max_grad_norm in [None, Some(0.5)] {
            let config = AdamConfig {
                lr: 1e-2,
                max_grad_norm,
                ..AdamConfig::default()
            };
            let (ours, theirs) = adam_pair(config, 6);
            for (a, b) in ours.iter().zip(&theirs) {
                let d = rel_diff(a, b);
                assert!(d < 1e-6, "{max_grad_norm:?}: {d}");
            }
        }
    }

    #[test]
    fn a_saved_and_reloaded_adam_steps_exactly_like_the_original() {
        let mut rng = SplitMix64::new(4);
        let init = [
            rand_tensor(&mut rng, &[300], 1.0),
            rand_tensor(&mut rng, &[4, 5], 1.0),
        ];
        let loss = |vs: &[Var]| {
            let mut total = Tensor::zeros((), candle_core::DType::F32, &Device::Cpu).unwrap();
            for v in vs {
                let t = v.as_tensor();
                total = (total + (t.sqr().unwrap() * 3.0).unwrap().sum_all().unwrap()).unwrap();
            }
            total
        };
        let config = AdamConfig {
            lr: 1e-2,
            ..AdamConfig::default()
        };
        let original_vars = vars(&init);
        let mut original = Adam::new(original_vars.clone(), config).unwrap();
        for _ in 0..3 {
            original
                .step(&loss(&original_vars).backward().unwrap())
                .unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("optimizer.safetensors");
        original.save(&path).unwrap();
        let now: Vec<Tensor> = original_vars
            .iter()
            .map(|v| v.as_tensor().copy().unwrap())
            .collect();
        let resumed_vars = vars(&now);
        let mut resumed = Adam::new(resumed_vars.clone(), config).unwrap();
        resumed.load(&path).unwrap();
        original
            .step(&loss(&original_vars).backward().unwrap())
            .unwrap();
        resumed
            .step(&loss(&resumed_vars).backward().unwrap())
            .unwrap();
        for (a, b) in original_vars.iter().zip(&resumed_vars) {
            assert_eq!(rel_diff(a.as_tensor(), b.as_tensor()), 0.0);
        }
        // A fresh optimizer (zero moments, step 1) would have moved differently.
        let mut fresh = Adam::new(vars(&now), config).unwrap();
        let fresh_vars = fresh.vars.clone();
        fresh.step(&loss(&fresh_vars).backward().unwrap()).unwrap();
        assert!(rel_diff(fresh_vars[0].as_tensor(), resumed_vars[0].as_tensor()) > 1e-6);
        // Moments of another policy's shapes are refused.
        let mut other = Adam::new(vars(&[rand_tensor(&mut rng, &[7], 1.0)]), config).unwrap();
        assert!(other.load(&path).is_err());
    }
}
