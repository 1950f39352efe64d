// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include <omp.h>

#include <algorithm>
#include <stdexcept>
#include <string>

#include "surfelcore/types.hpp"

namespace surfelcore {

int max_threads() { return std::max(kMaxThreads, omp_get_num_procs()); }

int resolve_num_threads(int num_threads) {
  const int cap = max_threads();
  if (num_threads > cap) {
    // libgomp cannot refuse a team it fails to create: it segfaults or calls exit(1). Refuse
    // here, before any region opens, so the caller gets an exception instead.
    throw std::invalid_argument("num_threads must be at most " + std::to_string(cap) + ", got " +
                                std::to_string(num_threads));
  }
  // OMP_NUM_THREADS may ask for anything: the same cap applies to the default.
  return num_threads > 0 ? num_threads : std::min(omp_get_max_threads(), cap);
}

}  // namespace surfelcore
