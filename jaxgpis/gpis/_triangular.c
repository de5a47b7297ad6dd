/* Triangular solves and a Cholesky row deletion on the leading n x n block of a capacity buffer.
 *
 * XLA FFI handlers (typed API, C ABI of xla/ffi/api/c_api.h shipped with jaxlib) behind
 * jaxgpis.gpis.triangular. Compiled on first use by jaxgpis/gpis/_native.py; plain C11.
 *
 * Storage: the GPIS keeps the upper factor U = L^T row-major in a (cap, cap) buffer, which is
 * exactly the lower factor L column-major with leading dimension cap: column j of L is the
 * contiguous run Lt[j * cap + j .. j * cap + n). Only the leading n x n triangle is read, so a
 * solve costs O(n^2) whatever the capacity. Right-hand sides X are row-major (rows, m); rows
 * >= n are left as they are (the identity padding of the factor).
 *
 * Kernels (GCC/Clang vector extensions, 32-byte vectors; an x86-64-v3 (AVX2 + FMA) and a
 * baseline clone picked at load time on x86-64; built with -ffp-contract=fast, as -std=c11
 * otherwise leaves every a * b + c unfused): forward substitution column-oriented, 12 columns
 * of L per sweep, with the loads of L shared by up to 16 right-hand sides (so one pass over L
 * serves them all; BLAS trsv reads L once per right-hand side, and OpenBLAS trsm with few
 * right-hand sides runs at half the bandwidth); back substitution as 4 dot products with
 * contiguous columns of L per step, one column at a time. Wider blocks go to BLAS trsm through
 * the function pointers of scipy.linalg.cython_blas (jaxgpis_tri_set_blas); without them the
 * own kernels take any width.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "xla/ffi/api/c_api.h"

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(JAXGPIS_NO_CLONES)
#if defined(JAXGPIS_CLONES_HASWELL) /* compilers that do not know x86-64-v3 (GCC < 11) */
#define CLONES __attribute__((target_clones("arch=haswell", "default")))
#else
#define CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#endif
#else
#define CLONES
#endif

#if defined(__GNUC__) || defined(__clang__)
#define INLINE static inline __attribute__((always_inline))
#else
#define INLINE static inline
#endif

/* Fortran BLAS trsm: side, uplo, transa, diag, m, n, alpha, a, lda, b, ldb (LP64 ints). */
typedef void dtrsm_t(const char*, const char*, const char*, const char*, const int*, const int*,
                     const double*, const double*, const int*, double*, const int*);
typedef void strsm_t(const char*, const char*, const char*, const char*, const int*, const int*,
                     const float*, const float*, const int*, float*, const int*);
static dtrsm_t* g_dtrsm = NULL;
static strsm_t* g_strsm = NULL;

void jaxgpis_tri_set_blas(void* dtrsm, void* strsm) {
  g_dtrsm = (dtrsm_t*)dtrsm;
  g_strsm = (strsm_t*)strsm;
}

int jaxgpis_tri_abi_version(void) { return 2; }

/* ------------------------------------------------------------------------------------------ */
/* kernels: L column-major (leading dimension ld); right-hand sides as contiguous columns       */

/* 32-byte vectors (GCC/Clang vector extensions): one AVX2 register, two SSE registers in the
   default clone. Loads and stores go through memcpy (unaligned moves). */
typedef double vd __attribute__((vector_size(32)));
typedef float vs __attribute__((vector_size(32)));
#define WD 4
#define WS 8

#define KERNELS(T, V, W, P)                                                                      \
  INLINE V P##_ld(const T* p) {                                                                  \
    V v;                                                                                         \
    memcpy(&v, p, sizeof v);                                                                     \
    return v;                                                                                    \
  }                                                                                              \
  INLINE void P##_st(T* p, V v) { memcpy(p, &v, sizeof v); }                                     \
                                                                                                 \
  /* L X = B for M columns X[r * ldx + i]: column-oriented, 12 columns of L per sweep; the     \
     loads of L are shared by all M right-hand sides, so L is read once, and each sweep reads  \
     and writes the right-hand sides below it once (12 columns rather than 4 per sweep: with   \
     M = 4 at n = 5000 the right-hand sides' traffic was the bound; 4.7-5.5 ms against 7.0-8.3 \
     in a C harness, 10-15 % faster in the fused JAX step). */                                 \
  CLONES static void P##_fwd(const T* L, int64_t ld, int64_t n, T* X, int64_t ldx, int64_t M,   \
                             T* coef /* 12 M scratch */) {                                       \
    int64_t j = 0;                                                                               \
    for (; j + 12 <= n; j += 12) {                                                               \
      const T* c = L + j * ld;                                                                   \
      for (int64_t r = 0; r < M; r++) { /* the 12 x 12 diagonal block, by rows */               \
        T* x = X + r * ldx + j;                                                                  \
        for (int q = 0; q < 12; q++) {                                                           \
          T s = x[q];                                                                            \
          for (int p = 0; p < q; p++) s -= c[p * ld + j + q] * x[p];                             \
          x[q] = s / c[q * ld + j + q];                                                          \
          coef[12 * r + q] = x[q];                                                               \
        }                                                                                        \
      }                                                                                          \
      const T *c0 = c, *c1 = c0 + ld, *c2 = c1 + ld, *c3 = c2 + ld, *c4 = c3 + ld,              \
              *c5 = c4 + ld, *c6 = c5 + ld, *c7 = c6 + ld, *c8 = c7 + ld, *c9 = c8 + ld,        \
              *c10 = c9 + ld, *c11 = c10 + ld;                                                   \
      int64_t i = j + 12;                                                                        \
      for (; i + W <= n; i += W) {                                                               \
        const V l0 = P##_ld(c0 + i), l1 = P##_ld(c1 + i), l2 = P##_ld(c2 + i),                   \
                l3 = P##_ld(c3 + i), l4 = P##_ld(c4 + i), l5 = P##_ld(c5 + i),                   \
                l6 = P##_ld(c6 + i), l7 = P##_ld(c7 + i), l8 = P##_ld(c8 + i),                   \
                l9 = P##_ld(c9 + i), l10 = P##_ld(c10 + i), l11 = P##_ld(c11 + i);               \
        for (int64_t r = 0; r < M; r++) {                                                        \
          const T* k = coef + 12 * r;                                                            \
          T* x = X + r * ldx + i;                                                                \
          P##_st(x, P##_ld(x) - ((l0 * k[0] + l1 * k[1] + l2 * k[2] + l3 * k[3]) +               \
                                 (l4 * k[4] + l5 * k[5] + l6 * k[6] + l7 * k[7]) +               \
                                 (l8 * k[8] + l9 * k[9] + l10 * k[10] + l11 * k[11])));          \
        }                                                                                        \
      }                                                                                          \
      for (; i < n; i++)                                                                         \
        for (int64_t r = 0; r < M; r++) {                                                        \
          const T* k = coef + 12 * r;                                                            \
          T s = 0;                                                                               \
          for (int q = 0; q < 12; q++) s += c[q * ld + i] * k[q];                                \
          X[r * ldx + i] -= s;                                                                   \
        }                                                                                        \
    }                                                                                            \
    for (; j < n; j++) {                                                                         \
      const T* c0 = L + j * ld;                                                                  \
      for (int64_t r = 0; r < M; r++) {                                                          \
        T* x = X + r * ldx;                                                                      \
        const T a = x[j] / c0[j];                                                                \
        x[j] = a;                                                                                \
        for (int64_t i = j + 1; i < n; i++) x[i] -= c0[i] * a;                                   \
      }                                                                                          \
    }                                                                                            \
  }                                                                                              \
                                                                                                 \
  /* L^T X = B for one column x: 4 dot products with contiguous columns of L per step, from     \
     the bottom up. */                                                                           \
  CLONES static void P##_bwd(const T* L, int64_t ld, int64_t n, T* x) {                          \
    int64_t j = n;                                                                               \
    for (; j % 4 != 0; j--) {                                                                    \
      const int64_t k = j - 1;                                                                   \
      const T* ck = L + k * ld;                                                                  \
      T s = x[k];                                                                                \
      for (int64_t i = k + 1; i < n; i++) s -= ck[i] * x[i];                                     \
      x[k] = s / ck[k];                                                                          \
    }                                                                                            \
    for (; j >= 4; j -= 4) {                                                                     \
      const int64_t k = j - 4;                                                                   \
      const T* c0 = L + k * ld;                                                                  \
      const T* c1 = c0 + ld;                                                                     \
      const T* c2 = c1 + ld;                                                                     \
      const T* c3 = c2 + ld;                                                                     \
      V v0 = {0}, v1 = {0}, v2 = {0}, v3 = {0};                                                  \
      int64_t i = j;                                                                             \
      for (; i + W <= n; i += W) {                                                               \
        const V xi = P##_ld(x + i);                                                              \
        v0 += P##_ld(c0 + i) * xi;                                                               \
        v1 += P##_ld(c1 + i) * xi;                                                               \
        v2 += P##_ld(c2 + i) * xi;                                                               \
        v3 += P##_ld(c3 + i) * xi;                                                               \
      }                                                                                          \
      T s0 = 0, s1 = 0, s2 = 0, s3 = 0;                                                          \
      for (int l = 0; l < W; l++) {                                                              \
        s0 += v0[l];                                                                             \
        s1 += v1[l];                                                                             \
        s2 += v2[l];                                                                             \
        s3 += v3[l];                                                                             \
      }                                                                                          \
      for (; i < n; i++) {                                                                       \
        s0 += c0[i] * x[i];                                                                      \
        s1 += c1[i] * x[i];                                                                      \
        s2 += c2[i] * x[i];                                                                      \
        s3 += c3[i] * x[i];                                                                      \
      }                                                                                          \
      const T d = (x[k + 3] - s3) / c3[k + 3];                                                   \
      const T c = (x[k + 2] - s2 - c2[k + 3] * d) / c2[k + 2];                                   \
      const T b = (x[k + 1] - s1 - c1[k + 2] * c - c1[k + 3] * d) / c1[k + 1];                   \
      x[k] = (x[k] - s0 - c0[k + 1] * b - c0[k + 2] * c - c0[k + 3] * d) / c0[k];                \
      x[k + 1] = b;                                                                              \
      x[k + 2] = c;                                                                              \
      x[k + 3] = d;                                                                              \
    }                                                                                            \
  }                                                                                              \
                                                                                                 \
  /* Row-major X (n rows used, m columns): one column in place; several through a column-major  \
     scratch copy (forward: all columns in one pass over L). 0 on success, -1 out of memory. */  \
  static int P##_solve(int upper, const T* L, int64_t ld, int64_t n, T* X, int64_t m) {          \
    if (m == 1) {                                                                                \
      T coef[12];                                                                                \
      if (upper)                                                                                 \
        P##_bwd(L, ld, n, X);                                                                    \
      else                                                                                       \
        P##_fwd(L, ld, n, X, n, 1, coef);                                                        \
      return 0;                                                                                  \
    }                                                                                            \
    T* S = (T*)malloc((size_t)(n * m + 12 * m) * sizeof(T));                                     \
    if (S == NULL) return -1;                                                                    \
    for (int64_t i = 0; i < n; i++)                                                              \
      for (int64_t r = 0; r < m; r++) S[r * n + i] = X[i * m + r];                               \
    if (upper)                                                                                   \
      for (int64_t r = 0; r < m; r++) P##_bwd(L, ld, n, S + r * n);                              \
    else                                                                                         \
      P##_fwd(L, ld, n, S, n, m, S + n * m);                                                     \
    for (int64_t i = 0; i < n; i++)                                                              \
      for (int64_t r = 0; r < m; r++) X[i * m + r] = S[r * n + i];                               \
    free(S);                                                                                     \
    return 0;                                                                                    \
  }                                                                                              \
                                                                                                 \
  /* Delete row/column i of G = U^T U in place (U row-major upper, ld), shifting the later rows  \
     and columns up/left by one; the trailing block gets the rank-one update with row i (Givens   \
     rotations, as LINPACK dchud), applied to w = U^{-T} r too. Row/column n-1 becomes the        \
     identity padding and w[n-1] = 0. x: scratch of n elements. */                               \
  CLONES static void P##_delete(T* U, int64_t ld, int64_t n, int64_t i, T* w, T* x) {            \
    if (i < 0 || i >= n) return;                                                                 \
    const int64_t nn = n - 1;                                                                    \
    const T* ui = U + i * ld;                                                                    \
    for (int64_t c = i; c < nn; c++) x[c] = ui[c + 1];                                           \
    T z = w[i];                                                                                  \
    for (int64_t r = 0; r < i; r++) {                                                            \
      T* ur = U + r * ld;                                                                        \
      memmove(ur + i, ur + i + 1, (size_t)(nn - i) * sizeof(T));                                 \
      ur[nn] = 0;                                                                                \
    }                                                                                            \
    for (int64_t k = i; k < nn; k++) {                                                           \
      T* dst = U + k * ld;                                                                       \
      const T* src = U + (k + 1) * ld;                                                           \
      const T lkk = src[k + 1], xk = x[k];                                                       \
      const T rr = (T)sqrt((double)lkk * lkk + (double)xk * xk);                                 \
      const T c = rr / lkk, s = xk / lkk, ic = 1 / c;                                            \
      dst[k] = rr;                                                                               \
      int64_t col = k + 1;                                                                       \
      for (; col + W <= nn; col += W) {                                                          \
        const V xv = P##_ld(x + col);                                                            \
        const V v = (P##_ld(src + col + 1) + s * xv) * ic;                                       \
        P##_st(x + col, c * xv - s * v);                                                         \
        P##_st(dst + col, v);                                                                    \
      }                                                                                          \
      for (; col < nn; col++) {                                                                  \
        const T v = (src[col + 1] + s * x[col]) * ic;                                            \
        x[col] = c * x[col] - s * v;                                                             \
        dst[col] = v;                                                                            \
      }                                                                                          \
      dst[nn] = 0;                                                                               \
      const T wk = (w[k + 1] + s * z) * ic;                                                      \
      z = c * z - s * wk;                                                                        \
      w[k] = wk;                                                                                 \
    }                                                                                            \
    U[nn * ld + nn] = 1;                                                                         \
    w[nn] = 0;                                                                                   \
  }

KERNELS(double, vd, WD, d)
KERNELS(float, vs, WS, s)

/* ------------------------------------------------------------------------------------------ */
/* FFI glue                                                                                    */

static XLA_FFI_Error* ffi_error(XLA_FFI_CallFrame* f, const char* msg) {
  XLA_FFI_Error_Create_Args a;
  memset(&a, 0, sizeof(a));
  a.struct_size = XLA_FFI_Error_Create_Args_STRUCT_SIZE;
  a.message = msg;
  a.errc = XLA_FFI_Error_Code_INVALID_ARGUMENT;
  return f->api->XLA_FFI_Error_Create(&a);
}

/* Returns 1 when the call was a metadata query or not the execute stage (nothing to do). */
static int ffi_preamble(XLA_FFI_CallFrame* f) {
  XLA_FFI_Extension_Base* e = f->extension_start;
  if (e != NULL && e->type == XLA_FFI_Extension_Metadata) {
    XLA_FFI_Metadata* md = ((XLA_FFI_Metadata_Extension*)e)->metadata;
    md->api_version.struct_size = XLA_FFI_Api_Version_STRUCT_SIZE;
    md->api_version.extension_start = NULL;
    md->api_version.major_version = XLA_FFI_API_MAJOR;
    md->api_version.minor_version = XLA_FFI_API_MINOR;
    md->traits = 0;
    return 1;
  }
  return f->stage != XLA_FFI_ExecutionStage_EXECUTE;
}

static XLA_FFI_Buffer* arg(XLA_FFI_CallFrame* f, int k) { return (XLA_FFI_Buffer*)f->args.args[k]; }
static XLA_FFI_Buffer* ret(XLA_FFI_CallFrame* f, int k) { return (XLA_FFI_Buffer*)f->rets.rets[k]; }

/* Up to this many right-hand sides the own kernels run (forward: one pass over L for all of them;
   backward: one pass per column); beyond, BLAS trsm when its pointer was set. */
#define FWD_OWN_MAX 16
#define BWD_OWN_MAX 2

static int64_t clamp(int64_t v, int64_t lo, int64_t hi) { return v < lo ? lo : (v > hi ? hi : v); }

static int same_dims(const XLA_FFI_Buffer* a, const XLA_FFI_Buffer* b) {
  if (a->rank != b->rank) return 0;
  for (int64_t k = 0; k < a->rank; k++)
    if (a->dims[k] != b->dims[k]) return 0;
  return 1;
}

/* args: Lt, li (int32), b, n (int32); ret x, the shape of b (aliased to it when XLA can).
   Unbatched: Lt (cap, cap), li and n scalars, b (cap,) or (cap, m). Batched: Lt (cap, cap) or
   (Bl, cap, cap), li and n (Bb,), b (Bb, cap, m). x[t] = L(li[t])^{-1} b[t] (or L^{-T}) on rows
   < n[t], b[t] elsewhere. */
static XLA_FFI_Error* solve(XLA_FFI_CallFrame* f, int upper) {
  if (ffi_preamble(f)) return NULL;
  if (f->args.size != 4 || f->rets.size != 1) return ffi_error(f, "jaxgpis triangular solve: arity");
  XLA_FFI_Buffer *Lt = arg(f, 0), *li = arg(f, 1), *b = arg(f, 2), *nv = arg(f, 3), *x = ret(f, 0);
  const int64_t rl = li->rank;
  const int64_t Bb = rl == 1 ? li->dims[0] : 1;
  const int ok = (Lt->rank == 2 || Lt->rank == 3) && Lt->dims[Lt->rank - 1] == Lt->dims[Lt->rank - 2] &&
                 rl <= 1 && same_dims(li, nv) && li->dtype == XLA_FFI_DataType_S32 &&
                 nv->dtype == XLA_FFI_DataType_S32 && Lt->dtype == b->dtype && same_dims(b, x) &&
                 (rl == 0 ? (b->rank == 1 || b->rank == 2) : (b->rank == 3 && b->dims[0] == Bb)) &&
                 b->dims[rl] == Lt->dims[Lt->rank - 1];
  if (!ok) return ffi_error(f, "jaxgpis triangular solve: bad operand shapes");
  const int64_t Bl = Lt->rank == 3 ? Lt->dims[0] : 1, cap = Lt->dims[Lt->rank - 1];
  const int64_t m = b->rank == rl + 1 ? 1 : b->dims[rl + 1];
  const int f64 = Lt->dtype == XLA_FFI_DataType_F64;
  if (!f64 && Lt->dtype != XLA_FFI_DataType_F32)
    return ffi_error(f, "jaxgpis triangular solve: float32 or float64 only");
  const size_t es = f64 ? sizeof(double) : sizeof(float);
  if (x->data != b->data) memcpy(x->data, b->data, (size_t)(Bb * cap * m) * es);
  const int32_t* lis = (const int32_t*)li->data;
  const int32_t* ns = (const int32_t*)nv->data;
  for (int64_t t = 0; t < Bb; t++) {
    const int64_t n = clamp(ns[t], 0, cap);
    const int64_t l = clamp(lis[t], 0, Bl - 1);
    if (n == 0 || m == 0) continue;
    /* wide blocks: BLAS trsm. Row-major X (n, m) is X^T (m, n) column-major, so L X = B is
       X^T L^T = B^T (side R, trans T) and L^T X = B is X^T L = B^T (side R, trans N). */
    const int blas = m > (upper ? BWD_OWN_MAX : FWD_OWN_MAX) &&
                     (f64 ? g_dtrsm != NULL : g_strsm != NULL) && cap <= INT32_MAX &&
                     n * m <= INT32_MAX;
    int rc = 0;
    const int im = (int)m, in = (int)n, ild = (int)cap;
    if (f64) {
      const double* L = (const double*)Lt->data + l * cap * cap;
      double* X = (double*)x->data + t * cap * m;
      if (blas) {
        const double one = 1.0;
        g_dtrsm("R", "L", upper ? "N" : "T", "N", &im, &in, &one, L, &ild, X, &im);
      } else {
        rc = d_solve(upper, L, cap, n, X, m);
      }
    } else {
      const float* L = (const float*)Lt->data + l * cap * cap;
      float* X = (float*)x->data + t * cap * m;
      if (blas) {
        const float one = 1.0f;
        g_strsm("R", "L", upper ? "N" : "T", "N", &im, &in, &one, L, &ild, X, &im);
      } else {
        rc = s_solve(upper, L, cap, n, X, m);
      }
    }
    if (rc != 0) return ffi_error(f, "jaxgpis triangular solve: out of memory");
  }
  return NULL;
}

XLA_FFI_Error* jaxgpis_solve_lower(XLA_FFI_CallFrame* f) { return solve(f, 0); }
XLA_FFI_Error* jaxgpis_solve_upper(XLA_FFI_CallFrame* f) { return solve(f, 1); }

/* args: Lt, w, i (int32), n (int32); rets Lt, w (aliased). Unbatched: Lt (cap, cap), w (cap,), i
   and n scalars; batched: Lt (B, cap, cap), w (B, cap), i and n (B,). */
XLA_FFI_Error* jaxgpis_chol_delete(XLA_FFI_CallFrame* f) {
  if (ffi_preamble(f)) return NULL;
  if (f->args.size != 4 || f->rets.size != 2) return ffi_error(f, "jaxgpis chol_delete: arity");
  XLA_FFI_Buffer *Lt = arg(f, 0), *w = arg(f, 1), *iv = arg(f, 2), *nv = arg(f, 3);
  XLA_FFI_Buffer *Lo = ret(f, 0), *wo = ret(f, 1);
  const int64_t r = iv->rank;
  const int ok = r <= 1 && same_dims(iv, nv) && Lt->rank == r + 2 && w->rank == r + 1 &&
                 Lt->dims[r] == Lt->dims[r + 1] && w->dims[r] == Lt->dims[r] &&
                 (r == 0 || (Lt->dims[0] == iv->dims[0] && w->dims[0] == iv->dims[0])) &&
                 iv->dtype == XLA_FFI_DataType_S32 && nv->dtype == XLA_FFI_DataType_S32 &&
                 w->dtype == Lt->dtype && same_dims(Lt, Lo) && same_dims(w, wo);
  if (!ok) return ffi_error(f, "jaxgpis chol_delete: bad operand shapes");
  const int64_t B = r == 1 ? iv->dims[0] : 1, cap = Lt->dims[r];
  const int f64 = Lt->dtype == XLA_FFI_DataType_F64;
  if (!f64 && Lt->dtype != XLA_FFI_DataType_F32)
    return ffi_error(f, "jaxgpis chol_delete: float32 or float64 only");
  const size_t es = f64 ? sizeof(double) : sizeof(float);
  if (Lo->data != Lt->data) memcpy(Lo->data, Lt->data, (size_t)(B * cap * cap) * es);
  if (wo->data != w->data) memcpy(wo->data, w->data, (size_t)(B * cap) * es);
  void* scratch = malloc((size_t)cap * es);
  if (scratch == NULL) return ffi_error(f, "jaxgpis chol_delete: out of memory");
  const int32_t* is = (const int32_t*)iv->data;
  const int32_t* ns = (const int32_t*)nv->data;
  for (int64_t t = 0; t < B; t++) {
    const int64_t n = clamp(ns[t], 0, cap);
    if (f64)
      d_delete((double*)Lo->data + t * cap * cap, cap, n, is[t], (double*)wo->data + t * cap,
               (double*)scratch);
    else
      s_delete((float*)Lo->data + t * cap * cap, cap, n, is[t], (float*)wo->data + t * cap,
               (float*)scratch);
  }
  free(scratch);
  return NULL;
}

/* args: Lt, block, start (int32), ok (int32); ret Lt (aliased). Unbatched: Lt (cap, cap), block
   (cap, k) row-major, start and ok scalars; batched: Lt (B, cap, cap), block (B, cap, k), start
   and ok (B,). Where ok != 0, columns [start, start + k) of Lt get rows [0, start + k) of block
   (the new rows of L: in the row-major upper factor a strided column, so only the n + k entries
   above the diagonal are touched, not the cap of a full column); the rows below are those of
   an upper-triangular factor, zero, and stay so. Where ok == 0 or the columns do not fit, Lt is
   unchanged. */
XLA_FFI_Error* jaxgpis_set_columns(XLA_FFI_CallFrame* f) {
  if (ffi_preamble(f)) return NULL;
  if (f->args.size != 4 || f->rets.size != 1) return ffi_error(f, "jaxgpis set_columns: arity");
  XLA_FFI_Buffer *Lt = arg(f, 0), *bl = arg(f, 1), *sv = arg(f, 2), *okv = arg(f, 3);
  XLA_FFI_Buffer* Lo = ret(f, 0);
  const int64_t r = sv->rank;
  const int ok = r <= 1 && same_dims(sv, okv) && Lt->rank == r + 2 && bl->rank == r + 2 &&
                 Lt->dims[r] == Lt->dims[r + 1] && bl->dims[r] == Lt->dims[r] &&
                 (r == 0 || (Lt->dims[0] == sv->dims[0] && bl->dims[0] == sv->dims[0])) &&
                 sv->dtype == XLA_FFI_DataType_S32 && okv->dtype == XLA_FFI_DataType_S32 &&
                 bl->dtype == Lt->dtype && same_dims(Lt, Lo);
  if (!ok) return ffi_error(f, "jaxgpis set_columns: bad operand shapes");
  const int64_t B = r == 1 ? sv->dims[0] : 1, cap = Lt->dims[r], k = bl->dims[r + 1];
  const int f64 = Lt->dtype == XLA_FFI_DataType_F64;
  if (!f64 && Lt->dtype != XLA_FFI_DataType_F32)
    return ffi_error(f, "jaxgpis set_columns: float32 or float64 only");
  const size_t es = f64 ? sizeof(double) : sizeof(float);
  if (Lo->data != Lt->data) memcpy(Lo->data, Lt->data, (size_t)(B * cap * cap) * es);
  const int32_t* ss = (const int32_t*)sv->data;
  const int32_t* oks = (const int32_t*)okv->data;
  for (int64_t t = 0; t < B; t++) {
    const int64_t s = ss[t];
    if (!oks[t] || s < 0 || k == 0 || s + k > cap) continue;
    /* a copy: the same bytes whatever the float type */
    const char* src = (const char*)bl->data + (size_t)(t * cap * k) * es;
    char* dst = (char*)Lo->data + (size_t)(t * cap * cap + s) * es;
    for (int64_t i = 0; i < s + k; i++)
      memcpy(dst + (size_t)(i * cap) * es, src + (size_t)(i * k) * es, (size_t)k * es);
  }
  return NULL;
}
