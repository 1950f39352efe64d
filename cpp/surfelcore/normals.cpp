// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/normals.hpp"

#include <omp.h>

#include <Eigen/Eigenvalues>
#include <flann/flann.hpp>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>

#include "surfelcore/parallel.hpp"
#include "surfelcore/radix_sort.hpp"

namespace surfelcore {

namespace {
using FlannIndex = flann::Index<flann::L2_Simple<float>>;
constexpr int kLeafSize = 12;
constexpr double kCollinearRatio = 1e-6;
/// |coordinate| up to which FLANN's float32 squared distances (3 * (2 * 1e17)^2) stay finite.
constexpr float kSearchCoordinate = 1e17f;

/// Refuses (std::invalid_argument naming `name`) a non-finite coordinate or one beyond
/// kSearchCoordinate: FLANN answers a NaN query with index 0 at distance 0, a NaN point corrupts
/// the others' answers, and overflowing squared distances crash it. knn_search's Python wrapper
/// checks first with row numbers; this keeps the core safe for every caller.
void check_searchable(const float* xyz, std::size_t rows, const char* name) {
  for (std::size_t i = 0; i < 3 * rows; ++i) {
    if (!(std::abs(xyz[i]) <= kSearchCoordinate)) {
      throw std::invalid_argument(std::string(name) +
                                  ": every coordinate must be finite and within 1e17 m");
    }
  }
}
}  // namespace

struct KnnIndex::Impl {
  flann::Matrix<float> data;
  FlannIndex index;
  Impl(const float* points, std::size_t size)
      : data(const_cast<float*>(points), size, 3),
        index(data, flann::KDTreeSingleIndexParams(kLeafSize)) {
    index.buildIndex();
  }
};

KnnIndex::KnnIndex(const float* points, std::size_t size) : size_(size) {
  if (size == 0) throw std::invalid_argument("points: cannot build a neighbour index on 0 points");
  check_searchable(points, size, "points");
  impl_ = std::make_unique<Impl>(points, size);
}

KnnIndex::~KnnIndex() = default;

void KnnIndex::search(const float* queries, std::size_t num_queries, int k, std::int64_t* indices,
                      float* sq_dists, int num_threads) const {
  if (k < 1 || static_cast<std::size_t>(k) > size_) {
    throw std::invalid_argument("k must be between 1 and the number of points");
  }
  check_searchable(queries, num_queries, "queries");
  const int nt = resolve_num_threads(num_threads);
  flann::SearchParams params(flann::FLANN_CHECKS_UNLIMITED, 0.0f, true);
  params.cores = 1;  // we parallelise over query blocks ourselves (deterministic, no nested pools)
  constexpr std::ptrdiff_t kBlock = 256;
  const auto nq = static_cast<std::ptrdiff_t>(num_queries);
  const std::ptrdiff_t num_blocks = (nq + kBlock - 1) / kBlock;
  detail::ParallelErrors errors;  // allocations and FLANN may throw: never out of the region
#pragma omp parallel num_threads(nt)
  {
    std::vector<std::size_t> idx;
    std::vector<float> dst;
    errors.run([&] {
      idx.resize(static_cast<std::size_t>(kBlock * k));
      dst.resize(static_cast<std::size_t>(kBlock * k));
    });
#pragma omp for schedule(dynamic, 4)
    for (std::ptrdiff_t b = 0; b < num_blocks; ++b) {
      errors.run([&] {
        const std::ptrdiff_t begin = b * kBlock;
        const auto count = static_cast<std::size_t>(std::min(kBlock, nq - begin));
        flann::Matrix<float> q(const_cast<float*>(queries + 3 * begin), count, 3);
        flann::Matrix<std::size_t> mi(idx.data(), count, static_cast<std::size_t>(k));
        flann::Matrix<float> md(dst.data(), count, static_cast<std::size_t>(k));
        impl_->index.knnSearch(q, mi, md, static_cast<std::size_t>(k), params);
        for (std::size_t j = 0; j < count * static_cast<std::size_t>(k); ++j) {
          indices[begin * k + static_cast<std::ptrdiff_t>(j)] = static_cast<std::int64_t>(idx[j]);
          sq_dists[begin * k + static_cast<std::ptrdiff_t>(j)] = dst[j];
        }
      });
    }
  }
  errors.rethrow();
}

namespace {

// ---------------------------------------------------------------------------------------------
// Self k-NN over Morton-ordered octree leaves (the fused KNN + PCA of estimate_normals).
//
// The points are sorted along a Morton curve and stored as SoA float arrays. The curve is cut
// into octree leaves: aligned cubes holding at most kLeafMax points, i.e. contiguous runs of the
// curve (fixed-size runs would straddle the curve's jumps and get boxes many times too large).
// An implicit complete binary tree over the leaves holds their bounding boxes. Queries are the
// points themselves, processed leaf by leaf in curve order:
//  1. each leaf gathers once the leaves whose boxes lie within a guessed reach of its own box
//     (1.5 x the k-th distance of the query just before it on the curve), sorted by that
//     box-to-box distance;
//  2. a query starts from a valid upper bound on its k-th distance when there is one (the
//     farthest neighbour of the previous query on the curve, by the triangle inequality), scans
//     its own leaf, then the gathered leaves nearest first, keeping the kk smallest (squared
//     distance, original index) keys; once kk are held the threshold shrinks to the current
//     k-th, and a leaf farther than it ends the scan;
//  3. the result is exact when the k-th distance found lies within the gathered reach (no leaf
//     outside the list can hold anything nearer); otherwise the list is widened to it and the
//     query searched again, which settles it. The guess therefore costs time, never exactness.
// The tie-break is canonical ((distance, index) order, as a stable brute force), so the answer
// depends neither on the thread count nor on the guesses. Squared distances are float32, with
// the same operation order for every candidate; bounds carry a relative slack of 2^-10 and box
// tests one of 2^-16, so rounding can never drop a point that belongs in the answer.

constexpr int kLeafMax = 64;   // points per octree leaf at most
constexpr int kChunk = 64;     // points scanned per mask (one bit each)
constexpr int kPad = kChunk;   // SIMD reads may run this far past the last point
constexpr float kFar = 1e18f;  // padding coordinate: squared distances stay finite (< 3.4e38)
constexpr float kMaxCoordinate = 1e17f;  // real points: padding stays the farthest thing
constexpr float kSlack = 1.0f + 1.0f / 1024.0f;
constexpr float kReachGuess = 1.5f;  // gathered lists reach this much beyond the guessed k-th

/// Axis-aligned box, padded to four lanes (lane 3 is 0 in both corners, so it adds nothing).
struct alignas(16) Box {
  float lo[4] = {kFar, kFar, kFar, 0.0f};
  float hi[4] = {-kFar, -kFar, -kFar, 0.0f};  // empty: every distance to it is huge, never NaN
};

#if defined(__SSE2__)
inline float hsum3(__m128 v) {  // v[0] + v[1] + v[2] (+ v[3] == 0)
  const __m128 s = _mm_add_ps(v, _mm_movehl_ps(v, v));
  return _mm_cvtss_f32(_mm_add_ss(s, _mm_shuffle_ps(s, s, 1)));
}
#endif

/// Squared distance from q (4 lanes, q[3] == 0) to box b; 0 inside.
inline float box_sq_dist(const float* q, const Box& b) {
#if defined(__SSE2__)
  const __m128 vq = _mm_load_ps(q);
  const __m128 d =
      _mm_max_ps(_mm_max_ps(_mm_sub_ps(_mm_load_ps(b.lo), vq), _mm_sub_ps(vq, _mm_load_ps(b.hi))),
                 _mm_setzero_ps());
  return hsum3(_mm_mul_ps(d, d));
#else
  float s = 0.0f;
  for (int a = 0; a < 3; ++a) {
    const float d = std::max(std::max(b.lo[a] - q[a], q[a] - b.hi[a]), 0.0f);
    s += d * d;
  }
  return s;
#endif
}

/// Squared distance between two boxes; 0 when they touch or overlap.
inline float box_box_sq_dist(const Box& u, const Box& v) {
#if defined(__SSE2__)
  const __m128 d = _mm_max_ps(_mm_max_ps(_mm_sub_ps(_mm_load_ps(u.lo), _mm_load_ps(v.hi)),
                                         _mm_sub_ps(_mm_load_ps(v.lo), _mm_load_ps(u.hi))),
                              _mm_setzero_ps());
  return hsum3(_mm_mul_ps(d, d));
#else
  float s = 0.0f;
  for (int a = 0; a < 3; ++a) {
    const float d = std::max(std::max(u.lo[a] - v.hi[a], v.lo[a] - u.hi[a]), 0.0f);
    s += d * d;
  }
  return s;
#endif
}

inline float dist(const float* a, const float* b) {
  const float dx = a[0] - b[0], dy = a[1] - b[1], dz = a[2] - b[2];
  return std::sqrt(dx * dx + dy * dy + dz * dz);
}

/// Spreads the low 21 bits of v so that two zero bits follow each one.
inline std::uint64_t spread_bits(std::uint64_t v) {
  v &= 0x1fffff;
  v = (v | v << 32) & 0x1f00000000ffffull;
  v = (v | v << 16) & 0x1f0000ff0000ffull;
  v = (v | v << 8) & 0x100f00f00f00f00full;
  v = (v | v << 4) & 0x10c30c30c30c30c3ull;
  v = (v | v << 2) & 0x1249249249249249ull;
  return v;
}

/// A squared distance and an original point index in one word: unsigned order on it is
/// (distance, index) order because non-negative floats order like their bit patterns.
inline std::uint64_t rank_key(float sq_dist, std::uint32_t index) {
  std::uint32_t bits;
  std::memcpy(&bits, &sq_dist, sizeof bits);
  return (static_cast<std::uint64_t>(bits) << 32) | index;
}

inline float rank_dist(std::uint64_t key) {
  const auto bits = static_cast<std::uint32_t>(key >> 32);
  float d;
  std::memcpy(&d, &bits, sizeof d);
  return d;
}

inline std::uint32_t rank_index(std::uint64_t key) { return static_cast<std::uint32_t>(key); }

/// Sorts keys[0..n), n <= 16, with Batcher's odd-even merge network (63 compare-exchanges on a
/// padded copy): no data-dependent branch, unlike an insertion sort of random keys.
inline void sort_small(std::uint64_t* keys, std::size_t n) {
  static constexpr std::uint8_t kPairs[63][2] = {
      {0, 1},   {2, 3},   {0, 2},   {1, 3},   {1, 2},   {4, 5},  {6, 7},   {4, 6},   {5, 7},
      {5, 6},   {0, 4},   {2, 6},   {2, 4},   {1, 5},   {3, 7},  {3, 5},   {1, 2},   {3, 4},
      {5, 6},   {8, 9},   {10, 11}, {8, 10},  {9, 11},  {9, 10}, {12, 13}, {14, 15}, {12, 14},
      {13, 15}, {13, 14}, {8, 12},  {10, 14}, {10, 12}, {9, 13}, {11, 15}, {11, 13}, {9, 10},
      {11, 12}, {13, 14}, {0, 8},   {4, 12},  {4, 8},   {2, 10}, {6, 14},  {6, 10},  {2, 4},
      {6, 8},   {10, 12}, {1, 9},   {5, 13},  {5, 9},   {3, 11}, {7, 15},  {7, 11},  {3, 5},
      {7, 9},   {11, 13}, {1, 2},   {3, 4},   {5, 6},   {7, 8},  {9, 10},  {11, 12}, {13, 14}};
  std::uint64_t v[16];
  for (std::size_t i = 0; i < 16; ++i) v[i] = i < n ? keys[i] : ~std::uint64_t{0};
    // Fully unrolled, so the indices are constants and v lives in registers; the select is
    // written so that compilers emit conditional moves (std::min/std::max became branches).
#pragma GCC unroll 63
  for (int c = 0; c < 63; ++c) {
    const std::uint64_t a = v[kPairs[c][0]], b = v[kPairs[c][1]];
    const bool swap = b < a;
    v[kPairs[c][0]] = swap ? b : a;
    v[kPairs[c][1]] = swap ? a : b;
  }
  std::copy(v, v + n, keys);
}

struct LeafTree {
  std::size_t size = 0;
  std::size_t num_leaves = 0;
  std::size_t first_leaf = 0;             ///< node index of leaf 0 (a power of two)
  std::vector<std::uint32_t> leaf_begin;  ///< leaf l holds curve positions [begin[l], begin[l+1])
  std::vector<float> x, y, z;             ///< curve order, then kPad points at kFar
  std::vector<std::uint32_t> ids;         ///< curve position -> original index (padding: ~0)
  std::vector<std::uint32_t> pos;         ///< original index -> curve position
  std::vector<Box> nodes;                 ///< node 1 is the root, children of i: 2i and 2i + 1

  const Box& leaf_box(std::size_t l) const { return nodes[first_leaf + l]; }
};

LeafTree build_leaf_tree(const float* points, std::size_t m, int nt) {
  if (m >= std::numeric_limits<std::uint32_t>::max()) {
    throw std::invalid_argument("points: 2^32 - 1 or more points are not supported");
  }
  LeafTree t;
  t.size = m;
  // Cheap per-point loops: small inputs are not worth waking threads for.
  const int team = static_cast<int>(std::max<std::size_t>(
      1, std::min<std::size_t>(static_cast<std::size_t>(nt), m / detail::kMinPerThread)));
  float lo[3], hi[3];
  for (int a = 0; a < 3; ++a) {
    lo[a] = std::numeric_limits<float>::max();
    hi[a] = std::numeric_limits<float>::lowest();
  }
  bool finite = true;
#pragma omp parallel for num_threads(team) schedule(static) \
    reduction(min : lo[:3]) reduction(max : hi[:3]) reduction(&& : finite)
  for (std::ptrdiff_t si = 0; si < static_cast<std::ptrdiff_t>(m); ++si) {
    const auto i = static_cast<std::size_t>(si);
    for (std::size_t a = 0; a < 3; ++a) {
      const float v = points[3 * i + a];
      finite = finite && std::isfinite(v);
      lo[a] = std::min(lo[a], v);
      hi[a] = std::max(hi[a], v);
    }
  }
  if (!finite) throw std::invalid_argument("points: every coordinate must be finite");
  // Squared float32 distances must stay finite and the kFar padding farther than any point:
  // beyond this an infinite k-th distance made the widening loop of the search spin forever.
  for (int a = 0; a < 3; ++a) {
    if (!(std::max(std::abs(lo[a]), std::abs(hi[a])) <= kMaxCoordinate)) {
      throw std::invalid_argument(
          "points: coordinates beyond 1e17 m from the voxel grid's centre (a cloud that wide, or "
          "voxel_size above 2e17 m) are not supported by the neighbour search (float32 squared "
          "distances would overflow)");
    }
  }
  // Morton code on a cubic grid over the bounding box, the point index in the low bits so that
  // one 64-bit word carries both through the sort. A surface of m points needs about
  // log2(m) / 2 bits per axis to give each point its own cell; two more keep the curve local,
  // and fewer bits mean fewer radix passes (KITTI at 0.3 m: 10 bits, 3 passes).
  const int index_bits = std::max(1, detail::bit_width(m - 1));
  const int axis_bits =
      std::clamp((detail::bit_width(m) + 1) / 2 + 2, 8, std::min(16, (64 - index_bits) / 3));
  const int code_bits = 3 * axis_bits;
  double extent = 0.0;
  for (int a = 0; a < 3; ++a) extent = std::max(extent, double{hi[a]} - double{lo[a]});
  const double cells = static_cast<double>((std::uint64_t{1} << axis_bits) - 1);
  const double scale = extent > 0.0 ? cells / extent : 0.0;
  detail::RawBuffer<std::uint64_t> code_buf(m), code_tmp(m);
  std::uint64_t* codes = code_buf.get();
#pragma omp parallel for num_threads(team) schedule(static)
  for (std::ptrdiff_t si = 0; si < static_cast<std::ptrdiff_t>(m); ++si) {
    const auto i = static_cast<std::size_t>(si);
    std::uint64_t code = 0;
    for (std::size_t a = 0; a < 3; ++a) {
      const double c = (double{points[3 * i + a]} - double{lo[a]}) * scale;
      code |= spread_bits(static_cast<std::uint64_t>(std::min(c, cells))) << a;
    }
    codes[i] = (code << index_bits) | i;
  }
  codes = detail::radix_sort(
      codes, code_tmp.get(), m, code_bits,
      [index_bits](std::uint64_t v) { return v >> index_bits; }, nt);

  t.x.assign(m + kPad, kFar);
  t.y.assign(m + kPad, kFar);
  t.z.assign(m + kPad, kFar);
  t.ids.assign(m + kPad, std::numeric_limits<std::uint32_t>::max());
  t.pos.resize(m);
  const std::uint64_t index_mask = (std::uint64_t{1} << index_bits) - 1;
#pragma omp parallel for num_threads(team) schedule(static)
  for (std::ptrdiff_t sj = 0; sj < static_cast<std::ptrdiff_t>(m); ++sj) {
    const auto j = static_cast<std::size_t>(sj);
    const auto i = static_cast<std::uint32_t>(codes[j] & index_mask);
    t.ids[j] = i;
    t.pos[i] = static_cast<std::uint32_t>(j);
    t.x[j] = points[3 * std::size_t{i}];
    t.y[j] = points[3 * std::size_t{i} + 1];
    t.z[j] = points[3 * std::size_t{i} + 2];
  }

  // Octree leaves: split a run of the curve on its next 3 code bits until it holds at most
  // kLeafMax points; children are visited in curve order, so leaves come out in curve order.
  const auto cell = [&](std::size_t j) { return codes[j] >> index_bits; };
  struct Run {
    std::size_t begin, end;
    int level;
  };
  std::vector<Run> stack{{0, m, 0}};
  while (!stack.empty()) {
    const Run r = stack.back();
    stack.pop_back();
    if (r.end - r.begin <= static_cast<std::size_t>(kLeafMax) || r.level == axis_bits) {
      for (std::size_t b = r.begin; b < r.end; b += kLeafMax) {  // a full finest cell: chunk it
        t.leaf_begin.push_back(static_cast<std::uint32_t>(b));
      }
      continue;
    }
    const int shift = code_bits - 3 * (r.level + 1);
    std::size_t bounds[9];
    bounds[0] = r.begin;
    bounds[8] = r.end;
    for (std::uint64_t c = 1; c < 8; ++c) {
      std::size_t lo_j = bounds[c - 1], hi_j = r.end;  // first j with child digit >= c
      while (lo_j < hi_j) {
        const std::size_t mid = lo_j + (hi_j - lo_j) / 2;
        if (((cell(mid) >> shift) & 7) < c) {
          lo_j = mid + 1;
        } else {
          hi_j = mid;
        }
      }
      bounds[c] = lo_j;
    }
    for (int c = 7; c >= 0; --c) {
      if (bounds[c + 1] > bounds[c]) stack.push_back({bounds[c], bounds[c + 1], r.level + 1});
    }
  }
  t.num_leaves = t.leaf_begin.size();
  t.leaf_begin.push_back(static_cast<std::uint32_t>(m));

  t.first_leaf = 1;
  while (t.first_leaf < t.num_leaves) t.first_leaf <<= 1;
  t.nodes.assign(2 * t.first_leaf, Box{});
  for (std::size_t l = 0; l < t.num_leaves; ++l) {
    Box& box = t.nodes[t.first_leaf + l];
    for (std::size_t j = t.leaf_begin[l]; j < t.leaf_begin[l + 1]; ++j) {
      const float p[3] = {t.x[j], t.y[j], t.z[j]};
      for (int a = 0; a < 3; ++a) {
        box.lo[a] = std::min(box.lo[a], p[a]);
        box.hi[a] = std::max(box.hi[a], p[a]);
      }
    }
  }
  for (std::size_t i = t.first_leaf - 1; i >= 1; --i) {
    const Box &l = t.nodes[2 * i], &r = t.nodes[2 * i + 1];
    for (int a = 0; a < 3; ++a) {
      t.nodes[i].lo[a] = std::min(l.lo[a], r.lo[a]);
      t.nodes[i].hi[a] = std::max(l.hi[a], r.hi[a]);
    }
  }
  return t;
}

/// Per-thread scratch of the query loop, allocated once per thread and reused by every query.
struct Scratch {
  std::vector<std::uint64_t> leaves;  ///< gathered leaves: (box distance bits << 32) | leaf
  float reach2 = -1.0f;               ///< the gathered list holds every leaf within this
  std::vector<std::uint32_t> stack;
  std::vector<std::uint64_t> top;  ///< rank keys of the best candidates so far
  std::size_t count = 0;           ///< how many of top[] are filled
  std::vector<float> window;
};

/// Squared distances from q to n points (SoA; reads up to a multiple of 4, which must be in
/// bounds) into d[], and a mask with bit j set when point j is within thr. The one place where
/// candidate distances are computed, so a point's key is the same whichever way it is met.
inline std::uint64_t sq_dists(const float* xs, const float* ys, const float* zs, int n,
                              const float* q, float* d, float thr = 0.0f) {
  std::uint64_t mask = 0;
#if defined(__SSE2__)
  const __m128 qx = _mm_set1_ps(q[0]), qy = _mm_set1_ps(q[1]), qz = _mm_set1_ps(q[2]);
  const __m128 th = _mm_set1_ps(thr);
  for (int j = 0; j < n; j += 4) {
    const __m128 dx = _mm_sub_ps(_mm_loadu_ps(xs + j), qx);
    const __m128 dy = _mm_sub_ps(_mm_loadu_ps(ys + j), qy);
    const __m128 dz = _mm_sub_ps(_mm_loadu_ps(zs + j), qz);
    const __m128 dd =
        _mm_add_ps(_mm_add_ps(_mm_mul_ps(dx, dx), _mm_mul_ps(dy, dy)), _mm_mul_ps(dz, dz));
    _mm_storeu_ps(d + j, dd);
    mask |= static_cast<std::uint64_t>(_mm_movemask_ps(_mm_cmple_ps(dd, th))) << j;
  }
#else
  for (int j = 0; j < n; ++j) {
    const float dx = xs[j] - q[0], dy = ys[j] - q[1], dz = zs[j] - q[2];
    d[j] = dx * dx + dy * dy + dz * dz;  // the SSE2 path's operation order
    mask |= static_cast<std::uint64_t>(d[j] <= thr) << j;
  }
#endif
  return n == 64 ? mask : mask & ((std::uint64_t{1} << n) - 1);
}

inline void sort_keys(std::uint64_t* keys, std::size_t n) {
  if (n <= 16) {
    sort_small(keys, n);
  } else {
    std::sort(keys, keys + n);
  }
}

/// The search state of one query: its best kk keys so far (s.top, s.count) and the threshold.
class Query {
 public:
  Query(const LeafTree& t, const float* q, float tau, std::size_t kk, Scratch& s)
      : t_(t), q_(q), kk_(kk), s_(s), thr_(tau) {
    s_.count = 0;
  }

  /// Forgets the candidates held and starts again from threshold tau.
  void restart(float tau) {
    s_.count = 0;
    thr_ = tau;
  }

  /// Current pruning threshold: squared k-th distance once kk are held (tau before).
  float threshold() const { return thr_; }
  bool full() const { return s_.count == kk_; }

  /// Box tests prune only when the box is farther than the threshold by more than rounding, so
  /// a point whose computed squared distance is within the threshold is never pruned.
  bool may_hold(float box_d2) const { return box_d2 <= thr_ * kPruneSlack; }

  void scan(std::size_t l) {
    // In chunks of 64 points, one bit each in a mask (reads may run past the leaf's end: the
    // padding keeps them in bounds).
    const std::size_t begin = t_.leaf_begin[l], end = t_.leaf_begin[l + 1];
    for (std::size_t chunk = begin; chunk < end; chunk += kChunk) {
      alignas(16) float d[kChunk + 4];
      const auto n = static_cast<int>(std::min<std::size_t>(kChunk, end - chunk));
      std::uint64_t mask =
          sq_dists(t_.x.data() + chunk, t_.y.data() + chunk, t_.z.data() + chunk, n, q_, d, thr_);
      const std::uint32_t* ids = t_.ids.data() + chunk;
      std::uint64_t* top = s_.top.data();
      while (mask != 0) {
        const int j = __builtin_ctzll(mask);
        mask &= mask - 1;
        const std::uint64_t key = rank_key(d[j], ids[j]);
        if (s_.count < kk_) {  // filling: append, sort once full
          top[s_.count++] = key;
          if (s_.count == kk_) {
            sort_keys(top, kk_);
            thr_ = std::min(thr_, rank_dist(top[kk_ - 1]));
          }
        } else if (key < top[kk_ - 1]) {  // else the threshold shrank, or a tie, larger index
          // Branch-free insertion, the last key dropping out: new[i] = max(old[i-1],
          // min(old[i], key)). New keys often land near the front, where a shifting loop
          // would run long and its exit mispredict.
          for (std::size_t i = kk_ - 1; i > 0; --i) {
            const std::uint64_t before = top[i - 1], here = top[i];
            const std::uint64_t low = here < key ? here : key;
            top[i] = before > low ? before : low;
          }
          top[0] = top[0] < key ? top[0] : key;
          thr_ = rank_dist(top[kk_ - 1]);
        }
      }
    }
  }

  /// Scans the own leaf, then the gathered leaves nearest first (the list is sorted by box
  /// distance to the own leaf's box, a lower bound of the distance to q).
  void scan_gathered(std::size_t own) {
    scan(own);
    for (const std::uint64_t g : s_.leaves) {
      if (!may_hold(rank_dist(g))) break;
      const std::uint32_t l = rank_index(g);
      if (l != own && may_hold(box_sq_dist(q_, t_.leaf_box(l)))) scan(l);
    }
  }

  /// Ascending order of the held keys (a no-op once full, where they are kept sorted).
  void finish() {
    if (!full()) std::sort(s_.top.begin(), s_.top.begin() + static_cast<std::ptrdiff_t>(s_.count));
  }

 private:
  static constexpr float kPruneSlack = 1.0f + 1.0f / 65536.0f;
  const LeafTree& t_;
  const float* q_;
  std::size_t kk_;
  Scratch& s_;
  float thr_;
};

/// Gathers into s.leaves every leaf whose box lies within sqrt(r2) of `box`, sorted by that
/// distance (ties by leaf index).
void gather_leaves(const LeafTree& t, const Box& box, float r2, Scratch& s) {
  s.leaves.clear();
  s.reach2 = r2;
  const auto first_leaf = static_cast<std::uint32_t>(t.first_leaf);
  if (first_leaf == 1) {  // a single leaf: it is the root
    s.leaves.push_back(rank_key(box_box_sq_dist(box, t.nodes[1]), 0));
    return;
  }
  // Children are tested when their parent is expanded, so every node is tested once and only
  // nodes within reach are pushed; leaves go straight to the list.
  std::uint32_t* stack = s.stack.data();
  std::size_t depth = 0;
  stack[depth++] = 1;
  while (depth > 0) {
    const std::uint32_t c = 2 * stack[--depth];
    const float d0 = box_box_sq_dist(box, t.nodes[c]);
    const float d1 = box_box_sq_dist(box, t.nodes[c + 1]);
    if (c >= first_leaf) {
      const std::uint32_t l = c - first_leaf;  // padding leaves (l >= num_leaves) are skipped
      if (d0 <= r2 && l < t.num_leaves) s.leaves.push_back(rank_key(d0, l));
      if (d1 <= r2 && l + 1 < t.num_leaves) s.leaves.push_back(rank_key(d1, l + 1));
    } else {
      if (d1 <= r2) stack[depth++] = c + 1;
      if (d0 <= r2) stack[depth++] = c;
    }
  }
  std::sort(s.leaves.begin(), s.leaves.end());
}

/// Upper bound on the k-th distance of the point at curve position j from the points around it
/// on the curve: those of [begin, end), widened while they are fewer than kk.
float window_bound(const LeafTree& t, std::size_t j, std::size_t begin, std::size_t end,
                   std::size_t kk, std::vector<float>& window) {
  while (end - begin < kk) {
    if (begin > 0) --begin;
    if (end - begin < kk && end < t.size) ++end;
  }
  const float q[3] = {t.x[j], t.y[j], t.z[j]};
  window.clear();
  for (std::size_t w = begin; w < end; ++w) {
    const float p[3] = {t.x[w], t.y[w], t.z[w]};
    window.push_back(dist(q, p));
  }
  const auto kth = window.begin() + static_cast<std::ptrdiff_t>(kk - 1);
  std::nth_element(window.begin(), kth, window.end());
  return *kth;
}

/// @brief Eigen-decomposition of a positive semi-definite symmetric 3x3 matrix (xx, xy, xz, yy,
/// yz, zz): eigenvalues ascending in ev (in units of the matrix scaled by its largest entry,
/// which keeps their ratios) and a unit eigenvector of the smallest one in e0.
///
/// The smallest eigenvalue is the smallest root of the characteristic cubic, found by Newton's
/// method from 0: the cubic is increasing and concave there, so the iterates rise monotonically
/// to the root, and for a flat neighbourhood the first step already lands within
/// lambda0 / lambda1 of it; this is cheaper and, for tiny lambda0, more accurate than the
/// trigonometric closed form. The other two eigenvalues solve the remaining quadratic. The
/// eigenvector is the longest cross product of two rows of A - lambda0 I; when lambda0 is
/// (numerically) a double root, any unit vector orthogonal to the largest eigenvalue's
/// eigenvector is one, and when all three coincide, (1, 0, 0) is (as Eigen's computeDirect).
void symmetric_eigen3(const double* c, double* ev, double* e0) {
  double scale = 0.0;
  for (int i = 0; i < 6; ++i) scale = std::max(scale, std::abs(c[i]));
  e0[0] = 1.0;
  e0[1] = e0[2] = 0.0;
  ev[0] = ev[1] = ev[2] = 0.0;
  if (!(scale > 0.0) || !std::isfinite(scale)) return;
  const double xx = c[0] / scale, xy = c[1] / scale, xz = c[2] / scale;
  const double yy = c[3] / scale, yz = c[4] / scale, zz = c[5] / scale;
  // Characteristic polynomial: l^3 - tr l^2 + c1 l - det.
  const double tr = xx + yy + zz;
  const double c1 = xx * yy - xy * xy + xx * zz - xz * xz + yy * zz - yz * yz;
  const double det = xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz);
  double l0 = 0.0;
  if (det > 0.0 && c1 > 0.0) {
    // lambda0 never exceeds the mean eigenvalue, nor c1 / lambda2 <= 3 c1 / tr (c1 >= l0 l2,
    // l2 >= tr / 3). The second bound matters for a (near-)collinear neighbourhood: there det and
    // c1 are both rounding noise, and Newton's first step det / c1 lands anywhere up to tr / 3,
    // which made such neighbourhoods look planar (lambda_mid = max(l1, l0) passed the test). For
    // any other neighbourhood the iterates rise to lambda0 from below and never reach the cap.
    const double cap = std::min(tr / 3.0, 3.0 * c1 / tr);
    for (int it = 0; it < 64; ++it) {
      const double f = ((l0 - tr) * l0 + c1) * l0 - det;
      const double df = (3.0 * l0 - 2.0 * tr) * l0 + c1;
      if (!(f < 0.0) || !(df > 0.0)) break;
      const double next = std::min(l0 - f / df, cap);
      if (!(next > l0)) break;  // converged to rounding
      // Quadratic convergence: a step below 1e-6 of l0 leaves an error near 1e-12 of it. The
      // normal's error is about (error of lambda0) / lambda1, far below float32 resolution.
      const bool done = next - l0 <= 1e-6 * next;
      l0 = next;
      if (done) break;
    }
  }
  // lambda1 + lambda2 = tr - l0 and lambda1 * lambda2 = c1 - l0 (tr - l0).
  const double s = tr - l0;
  const double prod = std::max(c1 - l0 * s, 0.0);
  const double l2 = 0.5 * (s + std::sqrt(std::max(s * s - 4.0 * prod, 0.0)));
  const double l1 = l2 > 0.0 ? prod / l2 : 0.0;  // the stable root of the quadratic
  ev[0] = l0;
  ev[1] = std::max(l1, l0);
  ev[2] = l2;
  if (!(l2 > 0.0)) return;

  // Kernel of A - lambda I: the longest cross product of two of its rows, and its squared norm.
  const auto kernel = [&](double lambda, double* v) {
    const double r0[3] = {xx - lambda, xy, xz}, r1[3] = {xy, yy - lambda, yz},
                 r2[3] = {xz, yz, zz - lambda};
    const double c01[3] = {r0[1] * r1[2] - r0[2] * r1[1], r0[2] * r1[0] - r0[0] * r1[2],
                           r0[0] * r1[1] - r0[1] * r1[0]};
    const double c02[3] = {r0[1] * r2[2] - r0[2] * r2[1], r0[2] * r2[0] - r0[0] * r2[2],
                           r0[0] * r2[1] - r0[1] * r2[0]};
    const double c12[3] = {r1[1] * r2[2] - r1[2] * r2[1], r1[2] * r2[0] - r1[0] * r2[2],
                           r1[0] * r2[1] - r1[1] * r2[0]};
    const double n01 = c01[0] * c01[0] + c01[1] * c01[1] + c01[2] * c01[2];
    const double n02 = c02[0] * c02[0] + c02[1] * c02[1] + c02[2] * c02[2];
    const double n12 = c12[0] * c12[0] + c12[1] * c12[1] + c12[2] * c12[2];
    const double* best = c01;
    double n = n01;
    if (n02 > n) {
      best = c02;
      n = n02;
    }
    if (n12 > n) {
      best = c12;
      n = n12;
    }
    for (int a = 0; a < 3; ++a) v[a] = best[a];
    return n;
  };
  // Rows are O(1) after scaling, so a cross product this short means a double root.
  constexpr double kDegenerate = 1e-24;
  double v[3];
  const double n0 = kernel(l0, v);
  if (n0 > kDegenerate) {
    const double inv = 1.0 / std::sqrt(n0);
    for (int a = 0; a < 3; ++a) e0[a] = v[a] * inv;
    return;
  }
  double u[3];
  const double n2 = kernel(l2, u);
  if (!(n2 > kDegenerate)) return;  // all three (numerically) equal: keep (1, 0, 0)
  const double inv2 = 1.0 / std::sqrt(n2);
  for (int a = 0; a < 3; ++a) u[a] *= inv2;
  // Cross u with the axis it is least aligned with.
  const int axis = std::abs(u[0]) <= std::abs(u[1]) ? (std::abs(u[0]) <= std::abs(u[2]) ? 0 : 2)
                                                    : (std::abs(u[1]) <= std::abs(u[2]) ? 1 : 2);
  double w[3] = {0.0, 0.0, 0.0};
  w[axis] = 1.0;
  const double x[3] = {u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2],
                       u[0] * w[1] - u[1] * w[0]};
  const double inv = 1.0 / std::sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]);
  for (int a = 0; a < 3; ++a) e0[a] = x[a] * inv;
}

/// Adds one neighbour (rank key) to the PCA sums: offsets from (ox, oy, oz), their products,
/// and the distance (x, y, z, xx, xy, xz, yy, yz, zz, spacing), in double.
inline void add_neighbour(const LeafTree& t, std::uint64_t key, double ox, double oy, double oz,
                          double* sum) {
  const std::uint32_t p = t.pos[rank_index(key)];
  const double dx = t.x[p] - ox, dy = t.y[p] - oy, dz = t.z[p] - oz;
  const double add[10] = {dx,      dy,      dz,      dx * dx, dx * dy,
                          dx * dz, dy * dy, dy * dz, dz * dz, std::sqrt(double{rank_dist(key)})};
  for (int k = 0; k < 10; ++k) sum[k] += add[k];
}

/// PCA normal of the neighbourhood nb (rank keys; see estimate_normals for the rules) of the
/// point at curve position j; writes the outputs of that point.
void pca_normal(const LeafTree& t, const std::uint64_t* nb, std::size_t kk, std::size_t j,
                const Eigen::Vector3d& sensor, NormalsResult& out) {
  // Covariance in double, one pass over offsets from the point (small numbers, so the shifted
  // formula S2 - S1 S1^T / n loses nothing that matters), neighbours in (distance, index)
  // order, two at a time in the two lanes of an SSE2 register (lane sums are added at
  // the end: a fixed order, so results stay bitwise reproducible).
  const double ox = t.x[j], oy = t.y[j], oz = t.z[j];
  double sum[10];  // x, y, z, xx, xy, xz, yy, yz, zz, spacing
#if defined(__SSE2__)
  const __m128d vox = _mm_set1_pd(ox), voy = _mm_set1_pd(oy), voz = _mm_set1_pd(oz);
  __m128d acc[10];
  for (auto& v : acc) v = _mm_setzero_pd();
  std::size_t n = 0;
  for (; n + 2 <= kk; n += 2) {
    const std::uint32_t p0 = t.pos[rank_index(nb[n])], p1 = t.pos[rank_index(nb[n + 1])];
    const __m128d dx = _mm_sub_pd(_mm_set_pd(t.x[p1], t.x[p0]), vox);
    const __m128d dy = _mm_sub_pd(_mm_set_pd(t.y[p1], t.y[p0]), voy);
    const __m128d dz = _mm_sub_pd(_mm_set_pd(t.z[p1], t.z[p0]), voz);
    const __m128d d2 = _mm_set_pd(rank_dist(nb[n + 1]), rank_dist(nb[n]));
    acc[0] = _mm_add_pd(acc[0], dx);
    acc[1] = _mm_add_pd(acc[1], dy);
    acc[2] = _mm_add_pd(acc[2], dz);
    acc[3] = _mm_add_pd(acc[3], _mm_mul_pd(dx, dx));
    acc[4] = _mm_add_pd(acc[4], _mm_mul_pd(dx, dy));
    acc[5] = _mm_add_pd(acc[5], _mm_mul_pd(dx, dz));
    acc[6] = _mm_add_pd(acc[6], _mm_mul_pd(dy, dy));
    acc[7] = _mm_add_pd(acc[7], _mm_mul_pd(dy, dz));
    acc[8] = _mm_add_pd(acc[8], _mm_mul_pd(dz, dz));
    acc[9] = _mm_add_pd(acc[9], _mm_sqrt_pd(d2));
  }
  for (int k = 0; k < 10; ++k) {
    alignas(16) double lane[2];
    _mm_store_pd(lane, acc[k]);
    sum[k] = lane[0] + lane[1];
  }
  if (n < kk) {  // odd kk: the last neighbour
    add_neighbour(t, nb[n], ox, oy, oz, sum);
  }
#else
  for (double& v : sum) v = 0.0;
  for (std::size_t n = 0; n < kk; ++n) {
    add_neighbour(t, nb[n], ox, oy, oz, sum);
  }
#endif
  const std::size_t i = t.ids[j];
  out.mean_spacing[i] = kk > 1 ? static_cast<float>(sum[9] / static_cast<double>(kk - 1)) : 0.0f;
  const double inv_n = 1.0 / static_cast<double>(kk);
  const double cov[6] = {sum[3] - sum[0] * sum[0] * inv_n, sum[4] - sum[0] * sum[1] * inv_n,
                         sum[5] - sum[0] * sum[2] * inv_n, sum[6] - sum[1] * sum[1] * inv_n,
                         sum[7] - sum[1] * sum[2] * inv_n, sum[8] - sum[2] * sum[2] * inv_n};

  const Eigen::Vector3d to_sensor = sensor - Eigen::Vector3d(ox, oy, oz);
  Eigen::Vector3d normal;
  bool valid = false;
  if (kk >= 3) {
    double ev[3], e0[3];
    symmetric_eigen3(cov, ev, e0);
    if (ev[2] > 0.0 && ev[1] > kCollinearRatio * ev[2]) {
      normal = Eigen::Vector3d(e0[0], e0[1], e0[2]);
      valid = normal.allFinite();
    }
  }
  if (valid) {
    if (normal.dot(to_sensor) < 0.0) normal = -normal;
  } else {
    const double len = to_sensor.norm();
    normal = len > 0.0 ? Eigen::Vector3d(to_sensor / len) : Eigen::Vector3d::UnitZ();
  }
  for (Eigen::Index a = 0; a < 3; ++a) {
    out.normals[3 * i + static_cast<std::size_t>(a)] = static_cast<float>(normal[a]);
  }
  out.valid[i] = valid ? 1 : 0;
}

}  // namespace

NormalsResult estimate_normals(const Points3f& points, int k, const Eigen::Vector3d& sensor,
                               int num_threads) {
  const std::size_t m = points.size() / 3;
  if (k < 1) throw std::invalid_argument("k must be at least 1");
  if (m == 0) throw std::invalid_argument("points: cannot build a neighbour index on 0 points");
  const std::size_t kk = std::min<std::size_t>(static_cast<std::size_t>(k), m);
  const int nt = resolve_num_threads(num_threads);

  NormalsResult out;
  out.normals.resize(3 * m);
  out.valid.resize(m);
  out.mean_spacing.resize(m);

  const double t0 = omp_get_wtime();
  // Scoped, so that freeing the tree is timed with the search (large frees cost page work).
  auto tree_holder = std::make_unique<const LeafTree>(build_leaf_tree(points.data(), m, nt));
  const LeafTree& tree = *tree_holder;
  const double t1 = omp_get_wtime();

  std::size_t levels = 1;  // of the implicit tree: bounds the traversal stacks
  for (std::size_t n = tree.first_leaf; n > 1; n >>= 1) ++levels;
  const auto num_leaves = static_cast<std::ptrdiff_t>(tree.num_leaves);
  detail::ParallelErrors errors;  // the scratch vectors grow inside: never throw out of the region
#pragma omp parallel num_threads(nt)
  {
    Scratch s;
    std::vector<std::uint32_t> prev_nb;  // neighbours (original ids) of the last query
    errors.run([&] {
      s.top.resize(kk);
      s.stack.resize(levels + 2);
      prev_nb.resize(kk);
    });
    float prev_kth = 0.0f;
    bool has_prev = false;  // whether this thread has done a query yet
    std::size_t prev = 0;   // the curve position of its last one
#pragma omp for schedule(dynamic, 16)
    for (std::ptrdiff_t sl = 0; sl < num_leaves; ++sl) {
      errors.run([&] {
        const auto l = static_cast<std::size_t>(sl);
        const std::size_t begin = tree.leaf_begin[l], end = tree.leaf_begin[l + 1];
        s.reach2 = -1.0f;
        const Box& leaf_box = tree.leaf_box(l);
        for (std::size_t j = begin; j < end; ++j) {
          alignas(16) const float q[4] = {tree.x[j], tree.y[j], tree.z[j], 0.0f};
          // A valid upper bound on q's squared k-th distance makes the first leaves' scans
          // cheaper: the farthest neighbour of the previous query on the curve, when this thread
          // has just done it.
          const bool follows = has_prev && prev + 1 == j;
          float tau = std::numeric_limits<float>::max();
          if (follows) {
            float bound2 = 0.0f;
            for (std::size_t n = 0; n < kk; ++n) {
              const std::size_t p = tree.pos[prev_nb[n]];
              const float dx = tree.x[p] - q[0], dy = tree.y[p] - q[1], dz = tree.z[p] - q[2];
              bound2 = std::max(bound2, dx * dx + dy * dy + dz * dz);
            }
            tau = bound2 * (kSlack * kSlack * kSlack);
          }
          // The leaf's gathered list is a guess of how far its queries look (k-th distances vary
          // slowly along the curve); a query whose k-th distance turns out farther than the list
          // reaches is redone with a wider list, so the guess only costs time, never exactness.
          if (s.reach2 < 0.0f) {
            const float guess = follows ? prev_kth : window_bound(tree, j, begin, end, kk, s.window);
            const float reach = guess * kReachGuess;
            gather_leaves(tree, leaf_box, reach * reach, s);
          }
          Query query(tree, q, tau, kk, s);
          query.scan_gathered(l);
          // Exact only when the list reaches past the k-th distance found; otherwise widen the
          // list to that distance (a valid bound now) and search again, which settles it. Fewer
          // than kk found means the list fell short of tau: widen it to tau (or to everything
          // when there is no bound, or the list already covered tau, which cannot happen).
          while (!query.full() || query.threshold() * kSlack > s.reach2) {
            float bound2 = query.full() ? query.threshold() * kSlack : tau;
            if (!query.full() && tau * kSlack <= s.reach2) bound2 = std::numeric_limits<float>::max();
            const float reach2 = bound2 < std::numeric_limits<float>::max()
                                     ? bound2 * (kReachGuess * kReachGuess)
                                     : std::numeric_limits<float>::infinity();
            gather_leaves(tree, leaf_box, reach2, s);
            query.restart(bound2);
            query.scan_gathered(l);
          }
          query.finish();
          for (std::size_t n = 0; n < kk; ++n) prev_nb[n] = rank_index(s.top[n]);
          prev_kth = std::sqrt(rank_dist(s.top[kk - 1]));
          prev = j;
          has_prev = true;
          pca_normal(tree, s.top.data(), kk, j, sensor, out);
        }
      });
    }
  }
  errors.rethrow();
  tree_holder.reset();
  out.seconds_index = t1 - t0;
  out.seconds_knn_pca = omp_get_wtime() - t1;
  return out;
}

}  // namespace surfelcore
