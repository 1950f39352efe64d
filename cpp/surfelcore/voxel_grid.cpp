// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/voxel_grid.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "surfelcore/format.hpp"
#include "surfelcore/parallel.hpp"
#include "surfelcore/radix_sort.hpp"

namespace surfelcore {

namespace {

constexpr int kKeyBits = 21;
constexpr std::int64_t kMaxCells = std::int64_t{1} << kKeyBits;
constexpr double kMaxCellIndex = 4e18;  // |p / voxel_size| below this fits int64 with margin
// Beyond this magnitude float64 spaces coordinates 0.125 m or more apart: no voxel grid a point
// cloud uses makes sense there, so an overflowing cell blames the coordinates, not voxel_size.
constexpr double kMaxSaneCoordinate = 1e15;
constexpr double kFloatMax = std::numeric_limits<float>::max();

/// What cell_of made of a row.
enum class Row : std::uint8_t {
  kValid,
  kNonFinite,     ///< NaN/Inf coordinate: skipped
  kPlaceholder,   ///< exact (0, 0, 0) no-return: skipped
  kBadIntensity,  ///< finite coordinates, NaN/Inf intensity: skipped
  kOverflow,      ///< floor(p / voxel_size) beyond int64: an error (see voxel_downsample)
};

/// Row i as p and its integer cell floor(p / voxel_size), or why the row has no cell.
template <typename T>
inline Row cell_of(const PointsView<T>& points, const ValuesView<T>& intensity, std::size_t i,
                   double inv, std::int64_t* cell, Eigen::Vector3d& p) {
  p = points(i);
  if (!p.allFinite()) return Row::kNonFinite;
  if (p.x() == 0.0 && p.y() == 0.0 && p.z() == 0.0) return Row::kPlaceholder;
  if (intensity.present() && !std::isfinite(intensity(i))) return Row::kBadIntensity;
  for (int a = 0; a < 3; ++a) {
    const double x = p[a] * inv;
    if (!(std::abs(x) < kMaxCellIndex)) return Row::kOverflow;
    // floor(x) by truncation: std::floor is a library call without SSE4.1, and this runs twice
    // per input row. Exact for every |x| < 2^63 (beyond 2^53, x is already an integer).
    auto c = static_cast<std::int64_t>(x);
    c -= static_cast<double>(c) > x ? 1 : 0;
    cell[a] = c;
  }
  return Row::kValid;
}

/// The message for rows whose cell overflows int64: either the coordinates are absurdly large
/// or voxel_size is absurdly small for them. Only runs on the error path (a second read).
template <typename T>
std::string overflow_message(const PointsView<T>& points, double voxel_size) {
  double largest = 0.0;
  for (std::size_t i = 0; i < points.size; ++i) {
    const Eigen::Vector3d p = points(i);
    if (p.allFinite()) largest = std::max(largest, p.cwiseAbs().maxCoeff());
  }
  const std::string sizes = " (|p| / voxel_size must stay below 4e18; largest |coordinate| " +
                            detail::format_g(largest) + " m, voxel_size " +
                            detail::format_g(voxel_size) + " m)";
  if (largest >= kMaxSaneCoordinate) {
    return "points: coordinates are too large for a voxel grid" + sizes +
           ": subtract an origin near the data, or drop those rows";
  }
  return "voxel_size is too small for the coordinates of points" + sizes;
}

/// Rows per block of pass 1. Fixed, so that the summation order (input order within a block,
/// blocks in order) and hence every centroid bit is the same for any thread count.
constexpr std::size_t kBlockRows = 8192;
constexpr std::size_t kTableSlots = 2 * kBlockRows;  // power of two, load factor <= 1/2
constexpr std::uint32_t kEmptySlot = std::numeric_limits<std::uint32_t>::max();

/// The voxels one block of rows touches, in order of first appearance.
struct BlockVoxels {
  std::vector<std::int64_t> cells;  ///< 3 per voxel
  std::vector<double> sums;         ///< x, y, z, intensity per voxel
  std::vector<std::uint32_t> counts;
  std::size_t num_valid = 0;
  std::size_t num_bad_intensity = 0;  ///< finite rows skipped for their intensity alone
  std::size_t num_overflow = 0;       ///< rows whose cell would overflow int64
  bool intensity_overflow = false;    ///< a finite intensity beyond float32's range
  double max_intensity = -std::numeric_limits<double>::infinity();
  std::int64_t lo[3] = {std::numeric_limits<std::int64_t>::max(),
                        std::numeric_limits<std::int64_t>::max(),
                        std::numeric_limits<std::int64_t>::max()};
  std::int64_t hi[3] = {std::numeric_limits<std::int64_t>::min(),
                        std::numeric_limits<std::int64_t>::min(),
                        std::numeric_limits<std::int64_t>::min()};
  std::size_t size() const { return counts.size(); }
  const std::int64_t* cell(std::size_t v) const { return cells.data() + 3 * v; }
  const double* sum(std::size_t v) const { return sums.data() + 4 * v; }
  std::uint32_t count(std::size_t v) const { return counts[v]; }
};

inline std::size_t hash_cell(const std::int64_t* c) {
  std::uint64_t h = static_cast<std::uint64_t>(c[0]) * 0x9E3779B97F4A7C15ull;
  h ^= static_cast<std::uint64_t>(c[1]) * 0xC2B2AE3D27D4EB4Full;
  h ^= static_cast<std::uint64_t>(c[2]) * 0x165667B19E3779F9ull;
  return static_cast<std::size_t>(h ^ (h >> 29));
}

}  // namespace

template <typename T>
VoxelCloud voxel_downsample(const PointsView<T>& points, const ValuesView<T>& intensity,
                            double voxel_size, int num_threads) {
  if (!(voxel_size > 0.0) || !std::isfinite(voxel_size)) {
    throw std::invalid_argument("voxel_size must be a positive finite number");
  }
  const int nt = resolve_num_threads(num_threads);
  const std::size_t n = points.size;
  if (n > std::numeric_limits<std::uint32_t>::max()) {
    throw std::invalid_argument("points: more than 2^32 rows are not supported");
  }
  const double inv = 1.0 / voxel_size;
  const bool has_intensity = intensity.present();

  // Pass 1, per block of kBlockRows input rows (the blocks do not depend on the thread count):
  // a small open-addressing hash of the block's voxels accumulates each voxel's sums in input
  // order. One read of the input, and the hash stays in L1/L2.
  const std::size_t num_blocks = (n + kBlockRows - 1) / kBlockRows;
  std::vector<BlockVoxels> blocks(num_blocks);
  const int team = static_cast<int>(
      std::min<std::size_t>(static_cast<std::size_t>(nt), std::max<std::size_t>(num_blocks, 1)));
  detail::ParallelErrors errors;  // allocations below may throw: never out of the region
#pragma omp parallel num_threads(team)
  {
    // Per-thread scratch sized for the worst case (every row its own voxel), reused per block;
    // each block keeps an exact-size copy.
    std::vector<std::uint32_t> table;
    std::vector<std::int64_t> cells;
    std::vector<double> sums;
    std::vector<std::uint32_t> counts;
    errors.run([&] {
      table.resize(kTableSlots);
      cells.resize(3 * kBlockRows);
      sums.resize(4 * kBlockRows);
      counts.resize(kBlockRows);
    });
#pragma omp for schedule(dynamic, 1)
    for (std::ptrdiff_t sb = 0; sb < static_cast<std::ptrdiff_t>(num_blocks); ++sb) {
      errors.run([&] {
        const auto b = static_cast<std::size_t>(sb);
        BlockVoxels& bv = blocks[b];
        std::fill(table.begin(), table.end(), kEmptySlot);
        std::uint32_t nv = 0;
        std::int64_t cell[3];
        Eigen::Vector3d p;
        for (std::size_t i = b * kBlockRows, e = std::min(n, (b + 1) * kBlockRows); i < e; ++i) {
          if (has_intensity) {
            const double g = intensity(i);
            if (std::isfinite(g)) {
              if (g > bv.max_intensity) bv.max_intensity = g;
              // Would come out of the float32 outputs as +-Inf (1e300 did).
              if (std::abs(g) > kFloatMax) bv.intensity_overflow = true;
            }
          }
          const Row row = cell_of(points, intensity, i, inv, cell, p);
          if (row != Row::kValid) {
            bv.num_bad_intensity += row == Row::kBadIntensity ? 1 : 0;
            bv.num_overflow += row == Row::kOverflow ? 1 : 0;
            continue;
          }
          ++bv.num_valid;
          std::size_t slot = hash_cell(cell) & (kTableSlots - 1);
          std::uint32_t v;
          for (;;) {
            v = table[slot];
            if (v == kEmptySlot) {
              v = nv++;
              table[slot] = v;
              std::int64_t* c = cells.data() + 3 * std::size_t{v};
              double* sum = sums.data() + 4 * std::size_t{v};
              for (int a = 0; a < 3; ++a) {
                c[a] = cell[a];
                sum[a] = 0.0;
                bv.lo[a] = std::min(bv.lo[a], cell[a]);
                bv.hi[a] = std::max(bv.hi[a], cell[a]);
              }
              sum[3] = 0.0;
              counts[v] = 0;
              break;
            }
            const std::int64_t* c = cells.data() + 3 * std::size_t{v};
            if (c[0] == cell[0] && c[1] == cell[1] && c[2] == cell[2]) break;
            slot = (slot + 1) & (kTableSlots - 1);
          }
          double* sum = sums.data() + 4 * std::size_t{v};
          sum[0] += p.x();
          sum[1] += p.y();
          sum[2] += p.z();
          if (has_intensity) sum[3] += intensity(i);
          ++counts[v];
        }
        bv.cells.assign(cells.begin(), cells.begin() + 3 * std::ptrdiff_t{nv});
        bv.sums.assign(sums.begin(), sums.begin() + 4 * std::ptrdiff_t{nv});
        bv.counts.assign(counts.begin(), counts.begin() + std::ptrdiff_t{nv});
      });
    }
  }
  errors.rethrow();

  // The grid's bounding box, the offsets of each block's voxels in the concatenated list.
  std::int64_t lo[3], hi[3];
  for (int a = 0; a < 3; ++a) {
    lo[a] = std::numeric_limits<std::int64_t>::max();
    hi[a] = std::numeric_limits<std::int64_t>::min();
  }
  std::size_t num_valid = 0, num_bad_intensity = 0, num_overflow = 0;
  bool intensity_overflow = false;
  double max_intensity = -std::numeric_limits<double>::infinity();
  std::vector<std::size_t> offset(num_blocks + 1, 0);
  for (std::size_t b = 0; b < num_blocks; ++b) {
    num_valid += blocks[b].num_valid;
    num_bad_intensity += blocks[b].num_bad_intensity;
    num_overflow += blocks[b].num_overflow;
    intensity_overflow = intensity_overflow || blocks[b].intensity_overflow;
    max_intensity = std::max(max_intensity, blocks[b].max_intensity);
    offset[b + 1] = offset[b] + blocks[b].size();
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], blocks[b].lo[a]);
      hi[a] = std::max(hi[a], blocks[b].hi[a]);
    }
  }
  // A row too far out for the grid is an error, not a skipped row: a slightly nearer one fails
  // the extent check below, and dropping it silently would hide broken input.
  if (num_overflow > 0) throw std::invalid_argument(overflow_message(points, voxel_size));
  if (intensity_overflow) {
    throw std::invalid_argument(
        "intensity: values beyond the float32 range (|intensity| > 3.4e38) would come out as "
        "Inf; rescale intensity");
  }
  if (num_valid == 0) {
    if (num_bad_intensity > 0) {
      throw std::invalid_argument(
          "intensity: no valid point: every row with finite coordinates has a NaN/Inf intensity "
          "(such rows are skipped)");
    }
    throw std::invalid_argument("points: no valid point (all rows are NaN/Inf or (0, 0, 0))");
  }
  int axis_bits[3];
  for (int a = 0; a < 3; ++a) {
    if (hi[a] - lo[a] >= kMaxCells) {
      throw std::invalid_argument(
          "voxel_size is too small for the extent of points: the grid would need more than 2^21 "
          "voxels along an axis (extent " +
          std::to_string(static_cast<double>(hi[a] - lo[a]) * voxel_size) + " m)");
    }
    axis_bits[a] = detail::bit_width(static_cast<std::uint64_t>(hi[a] - lo[a]));
  }

  // Pass 2: the blocks' voxels sorted by voxel key, (z, y, x) relative to the box and packed as
  // tightly as the box allows (KITTI at 0.3 m: 27 bits, three radix passes). The entry index
  // rides in the low bits of the same word when both fit in 64 bits, else the two travel as a
  // pair. The sort is stable and entries are listed block by block, so the pieces of a voxel
  // split across blocks stay in block order.
  const std::size_t num_entries = offset[num_blocks];
  const int shift_y = axis_bits[0], shift_z = axis_bits[0] + axis_bits[1];
  const int key_bits = shift_z + axis_bits[2];
  const int index_bits = std::max(1, detail::bit_width(num_entries - 1));
  const auto key_of = [&](const std::int64_t* cell) {
    return (static_cast<std::uint64_t>(cell[2] - lo[2]) << shift_z) |
           (static_cast<std::uint64_t>(cell[1] - lo[1]) << shift_y) |
           static_cast<std::uint64_t>(cell[0] - lo[0]);
  };
  struct Entry {
    std::uint64_t key;
    std::uint32_t index;
  };
  const bool packed = key_bits + index_bits <= 64;
  const std::uint64_t index_mask = (std::uint64_t{1} << index_bits) - 1;
  detail::RawBuffer<std::uint64_t> word_buf(packed ? num_entries : 0),
      word_tmp(packed ? num_entries : 0);
  detail::RawBuffer<Entry> pair_buf(packed ? 0 : num_entries), pair_tmp(packed ? 0 : num_entries);
  // Entry e of the concatenated list: block block_of[e], voxel e - offset[block_of[e]].
  std::vector<std::uint32_t> block_of(num_entries);
  const int entry_team = static_cast<int>(std::max<std::size_t>(
      1, std::min<std::size_t>(static_cast<std::size_t>(nt), num_entries / detail::kMinPerThread)));
#pragma omp parallel for num_threads(entry_team) schedule(static)
  for (std::ptrdiff_t sb = 0; sb < static_cast<std::ptrdiff_t>(num_blocks); ++sb) {
    const auto b = static_cast<std::size_t>(sb);
    const BlockVoxels& bv = blocks[b];
    for (std::size_t v = 0; v < bv.size(); ++v) {
      const std::size_t e = offset[b] + v;
      const std::uint64_t key = key_of(bv.cell(v));
      block_of[e] = static_cast<std::uint32_t>(b);
      if (packed) {
        word_buf.get()[e] = (key << index_bits) | e;
      } else {
        pair_buf.get()[e] = {key, static_cast<std::uint32_t>(e)};
      }
    }
  }
  const std::uint64_t* words = nullptr;
  const Entry* pairs = nullptr;
  if (packed) {
    words = detail::radix_sort(
        word_buf.get(), word_tmp.get(), num_entries, key_bits,
        [index_bits](std::uint64_t v) { return v >> index_bits; }, nt);
  } else {
    pairs = detail::radix_sort(
        pair_buf.get(), pair_tmp.get(), num_entries, key_bits, [](const Entry& e) { return e.key; },
        nt);
  }
  const auto key_at = [&](std::size_t j) { return packed ? words[j] >> index_bits : pairs[j].key; };
  const auto entry_at = [&](std::size_t j) -> std::size_t {
    return packed ? static_cast<std::size_t>(words[j] & index_mask) : pairs[j].index;
  };

  // Voxel boundaries in the sorted list: voxel v holds sorted entries [starts[v], starts[v+1]).
  std::vector<std::size_t> starts;
  starts.reserve(num_entries + 1);
  for (std::size_t j = 0; j < num_entries; ++j) {
    if (j == 0 || key_at(j) != key_at(j - 1)) starts.push_back(j);
  }
  const std::size_t m = starts.size();
  starts.push_back(num_entries);

  VoxelCloud out;
  out.num_skipped = n - num_valid;
  out.max_intensity = max_intensity;
  out.centroids.resize(3 * m);
  out.local.resize(3 * m);
  out.counts.resize(m);
  if (has_intensity) out.intensity.resize(m);
  // Origin: centre of the occupied grid, so local coordinates stay small.
  for (int a = 0; a < 3; ++a) {
    out.origin[a] = 0.5 * static_cast<double>(lo[a] + hi[a] + 1) * voxel_size;
  }

  // Centroids: the block sums of a voxel added in block order (so the whole sum runs in input
  // order within each block, blocks in order: fixed, whatever the thread count), in double.
  // Dynamic chunks: a thread the OS deschedules then delays the loop by a chunk, not a half.
#pragma omp parallel for num_threads(nt) schedule(dynamic, 2048)
  for (std::ptrdiff_t sv = 0; sv < static_cast<std::ptrdiff_t>(m); ++sv) {
    const auto v = static_cast<std::size_t>(sv);
    double sum[4] = {0.0, 0.0, 0.0, 0.0};
    std::uint64_t count = 0;
    for (std::size_t j = starts[v]; j < starts[v + 1]; ++j) {
      const std::size_t e = entry_at(j);
      const BlockVoxels& bv = blocks[block_of[e]];
      const std::size_t local = e - offset[block_of[e]];
      const double* piece = bv.sum(local);
      for (int a = 0; a < 4; ++a) sum[a] += piece[a];
      count += bv.count(local);
    }
    const auto c = static_cast<double>(count);
    for (std::size_t a = 0; a < 3; ++a) {
      const double mean = sum[a] / c;
      out.centroids[3 * v + a] = mean;
      out.local[3 * v + a] = static_cast<float>(mean - out.origin[static_cast<Eigen::Index>(a)]);
    }
    out.counts[v] = static_cast<std::uint32_t>(count);
    // |mean| <= the largest |intensity| <= FLT_MAX (checked in pass 1): finite as float32.
    if (has_intensity) out.intensity[v] = static_cast<float>(sum[3] / c);
  }
  return out;
}

template VoxelCloud voxel_downsample<float>(const PointsView<float>&, const ValuesView<float>&,
                                            double, int);
template VoxelCloud voxel_downsample<double>(const PointsView<double>&, const ValuesView<double>&,
                                             double, int);

}  // namespace surfelcore
