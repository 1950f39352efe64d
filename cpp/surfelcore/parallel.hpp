// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Exceptions and OpenMP: an exception that leaves a parallel region (or a worksharing loop's
// iteration) calls std::terminate and kills the Python interpreter. Every body that can throw
// (allocations, FLANN) runs through ParallelErrors::run, and the first exception is rethrown on
// the calling thread once the region has closed.
#pragma once

#include <atomic>
#include <exception>

namespace surfelcore::detail {

class ParallelErrors {
 public:
  /// Runs f() unless an earlier body failed; captures what it throws. Every thread must still
  /// reach the region's worksharing constructs and barriers, so failing bodies return normally
  /// and later ones are skipped (the region finishes quickly, then rethrow() reports).
  template <typename F>
  void run(F&& f) noexcept {
    if (failed_.load(std::memory_order_relaxed)) return;
    try {
      f();
    } catch (...) {
#pragma omp critical(surfelcore_parallel_errors)
      {
        if (!error_) error_ = std::current_exception();
      }
      failed_.store(true, std::memory_order_relaxed);
    }
  }

  bool failed() const { return failed_.load(std::memory_order_relaxed); }

  /// Call after the region, on the thread that opened it.
  void rethrow() const {
    if (error_) std::rethrow_exception(error_);
  }

 private:
  std::atomic<bool> failed_{false};
  std::exception_ptr error_;
};

}  // namespace surfelcore::detail
