// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Internal: the exact nearest-neighbour search of the fine alignment (registration.cpp), in a
// header of its own so that the C++ tests can check it against brute force.
#pragma once

#include <algorithm>
#include <cstddef>
#include <limits>
#include <vector>

namespace surfelcore::detail {

/// Target points per kd-tree leaf. The answer does not depend on it (see NearestTree); 16 took
/// refine_pose on 13-22k surfels ~7 % faster than 8 (4: slower, 24 and 32: as 16).
inline constexpr std::size_t kLeafSize = 16;

/// Squared float32 distance accumulated x, y, z in float, as FLANN's L2_Simple does. The one
/// formula of NearestTree: a hint's distance must be the very number a leaf scan would compute.
inline float distance2(const float* q, const float* p) noexcept {
  float d2 = 0.0f;
  for (int a = 0; a < 3; ++a) {
    const float diff = q[a] - p[a];
    d2 += diff * diff;
  }
  return d2;
}

/// @brief Exact 1-NN over an (m, 3) float32 cloud: the correspondence search of refine().
///
/// Built once per refine() call (serially: it may throw std::bad_alloc, outside any parallel
/// region) and then queried one point at a time from inside the single parallel loop over source
/// blocks: a query allocates nothing and cannot throw, so no nested parallel region and no
/// per-block buffers are needed. The answer is the point with the smallest float32 squared
/// distance (accumulated x, y, z in float, as FLANN's L2_Simple does), ties to the smallest
/// index; it therefore does not depend on the tree's shape. The pruning bound is the squared
/// distance to the child's slab along each split axis, computed from the same float differences,
/// so by monotonic rounding it never exceeds the float distance of a point it prunes (exact).
///
/// A query may carry a hint, any point index (refine() passes the surfel's neighbour of the
/// previous iteration): the search starts with it as the best so far. Only subtrees whose bound
/// exceeds that best are pruned, so the answer is still the smallest (distance, index) of all
/// points, bit for bit the one without a hint; a good hint just prunes more. `points` must
/// outlive the tree (a hint's distance is read from it).
///
/// A query may also carry a radius bound `max_d2`: the answer is then the same smallest
/// (distance, index) among the points within it (float squared distance <= max_d2), kNone when
/// there is none. A query far from every point (a wrong start of refine() puts many there)
/// otherwise visits much of the tree before its distant nearest point is settled.
class NearestTree {
 public:
  static constexpr std::size_t kNone = std::numeric_limits<std::size_t>::max();

  NearestTree(const float* points, std::size_t size) : points_(points), entries_(size) {
    for (std::size_t i = 0; i < size; ++i) {
      entries_[i] = {{points[3 * i], points[3 * i + 1], points[3 * i + 2]}, i};
    }
    nodes_.reserve(2 * (size / kLeafSize + 1));
    build(0, size);
  }

  /// Index of the nearest point to q within `max_d2` (squared, float distance; default: any);
  /// kNone for a query with a NaN coordinate (and no hint) or with no point within `max_d2`.
  /// `hint`: a point index to start from, or kNone.
  std::size_t nearest(const float* q, std::size_t hint = kNone,
                      float max_d2 = std::numeric_limits<float>::infinity()) const noexcept {
    float off[3] = {0.0f, 0.0f, 0.0f};
    // The bound acts as a best so far with no index: a point at exactly max_d2 still wins.
    float best_d2 = max_d2;
    std::size_t best = kNone;
    if (hint < entries_.size()) {
      const float d2 = distance2(q, points_ + 3 * hint);
      if (d2 <= best_d2) {  // not NaN and within the bound: a valid best so far
        best_d2 = d2;
        best = hint;
      }
    }
    search(0, q, off, best_d2, best);
    return best;
  }

 private:
  /// A point and its index, stored in leaf order (a leaf is a contiguous run).
  struct Entry {
    float p[3];
    std::size_t id;
  };
  struct Node {
    std::size_t child[2] = {0, 0};   ///< 0 (the root, never a child): a leaf
    std::size_t begin = 0, end = 0;  ///< leaf: its run of entries_
    int axis = 0;
    float left_max = 0.0f;   ///< largest coordinate along axis in child[0]
    float right_min = 0.0f;  ///< smallest coordinate along axis in child[1]
  };

  /// Median split along the widest axis; leaves of at most kLeafSize points.
  std::size_t build(std::size_t begin, std::size_t end) {
    const std::size_t id = nodes_.size();
    nodes_.emplace_back();
    nodes_[id].begin = begin;
    nodes_[id].end = end;
    if (end - begin <= kLeafSize) return id;
    float lo[3], hi[3];
    for (int a = 0; a < 3; ++a) lo[a] = hi[a] = entries_[begin].p[a];
    for (std::size_t i = begin + 1; i < end; ++i) {
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min(lo[a], entries_[i].p[a]);
        hi[a] = std::max(hi[a], entries_[i].p[a]);
      }
    }
    int axis = 0;
    for (int a = 1; a < 3; ++a) {
      if (hi[a] - lo[a] > hi[axis] - lo[axis]) axis = a;
    }
    if (!(hi[axis] > lo[axis])) return id;  // every point the same: one leaf
    const std::size_t mid = begin + (end - begin) / 2;
    const auto at = [&](std::size_t i) {
      return entries_.begin() + static_cast<std::ptrdiff_t>(i);
    };
    std::nth_element(at(begin), at(mid), at(end), [axis](const Entry& x, const Entry& y) {
      return x.p[axis] < y.p[axis] || (x.p[axis] == y.p[axis] && x.id < y.id);
    });
    float left_max = entries_[begin].p[axis];
    for (std::size_t i = begin + 1; i < mid; ++i)
      left_max = std::max(left_max, entries_[i].p[axis]);
    // Before the recursion, which reorders each half: nothing after mid is smaller.
    const float right_min = entries_[mid].p[axis];
    const std::size_t left = build(begin, mid);
    const std::size_t right = build(mid, end);
    Node& node = nodes_[id];  // after the recursion: emplace_back may have moved the nodes
    node.child[0] = left;
    node.child[1] = right;
    node.axis = axis;
    node.left_max = left_max;
    node.right_min = right_min;
    return id;
  }

  void search(std::size_t index, const float* q, float* off, float& best_d2,
              std::size_t& best) const noexcept {
    const Node& node = nodes_[index];
    if (node.child[0] == 0) {
      for (std::size_t i = node.begin; i < node.end; ++i) {
        const Entry& e = entries_[i];
        const float d2 = distance2(q, e.p);
        if (d2 < best_d2 || (d2 == best_d2 && e.id < best)) {
          best_d2 = d2;
          best = e.id;
        }
      }
      return;
    }
    const int a = node.axis;
    const float gap_left = q[a] - node.left_max;    // > 0: q lies beyond the left child
    const float gap_right = node.right_min - q[a];  // > 0: q lies before the right child
    const bool left_first = gap_left <= gap_right;
    // The nearer child first, unconditionally (visiting more is always exact); then the other
    // unless its bound exceeds the best so far (<=: an equal distance may win by index).
    search(node.child[left_first ? 0 : 1], q, off, best_d2, best);
    const float old = off[a];
    off[a] = std::max(old, left_first ? gap_right : gap_left);
    const float bound = off[0] * off[0] + off[1] * off[1] + off[2] * off[2];
    if (bound <= best_d2) search(node.child[left_first ? 1 : 0], q, off, best_d2, best);
    off[a] = old;
  }

  const float* points_;         ///< the indexed cloud, by original index (for hints)
  std::vector<Entry> entries_;  ///< the points in leaf order
  std::vector<Node> nodes_;     ///< nodes_[0] is the root
};

}  // namespace surfelcore::detail
