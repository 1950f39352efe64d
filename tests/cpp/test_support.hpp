// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Shared helpers of the C++ tests: the real scans of ../shared/data (the tests that need one skip
// with the path when it is absent) and small deterministic synthetic clouds.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

namespace surfelcore::test {

/// The thread counts every "serial vs OpenMP" test compares against one thread (3: more threads
/// than the 2-core CI machine has, which changes the schedule).
inline const std::vector<int>& parallel_thread_counts() {
  static const std::vector<int> counts{2, 3, 4};
  return counts;
}

/// The data folder: $SURFELCORE_SHARED_DATA, else the one CMake saw (../shared/data).
inline std::string data_dir() {
  if (const char* env = std::getenv("SURFELCORE_SHARED_DATA")) return env;
  return SURFELCORE_TEST_DATA_DIR;
}

/// A KITTI-style .bin scan, (n, 4) float32 rows (x, y, z, intensity); empty when absent.
inline std::vector<float> read_scan(const std::string& relative) {
  std::ifstream in(data_dir() + "/" + relative, std::ios::binary | std::ios::ate);
  if (!in) return {};
  const auto bytes = static_cast<std::size_t>(in.tellg());
  std::vector<float> v(bytes / sizeof(float));
  in.seekg(0);
  in.read(reinterpret_cast<char*>(v.data()),
          static_cast<std::streamsize>(v.size() * sizeof(float)));
  v.resize(v.size() / 4 * 4);
  return v;
}

/// Deterministic uniform floats in [lo, hi) (a 64-bit LCG: the same numbers on every platform,
/// unlike std::uniform_real_distribution).
class Lcg {
 public:
  explicit Lcg(std::uint64_t seed)
      : state_(seed * 6364136223846793005ULL + 1442695040888963407ULL) {}
  double uniform(double lo, double hi) {
    state_ = state_ * 6364136223846793005ULL + 1442695040888963407ULL;
    return lo + (hi - lo) * static_cast<double>(state_ >> 11) * (1.0 / 9007199254740992.0);
  }

 private:
  std::uint64_t state_;
};

}  // namespace surfelcore::test
