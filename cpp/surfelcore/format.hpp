// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Numbers in the core's error messages, as Python's :g writes them.
#pragma once

#include <cstdio>
#include <string>

namespace surfelcore::detail {

/// %g: std::to_string prints 1e30 with 31 digits and 1e-300 as 0.000000.
inline std::string format_g(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", x);
  return buf;
}

}  // namespace surfelcore::detail
