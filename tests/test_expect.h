// Shared assertion helpers of the format tests.
#pragma once
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "base/error.h"

namespace tp_test {

// f() must throw tp::Error whose message contains every needle.
template <typename F>
void expect_error(F f, const std::vector<std::string>& needles) {
    try {
        f();
        ADD_FAILURE() << "no tp::Error thrown; expected one mentioning " << needles.back();
    } catch (const tp::Error& e) {
        std::string msg = e.what();
        for (const auto& n : needles) EXPECT_NE(msg.find(n), std::string::npos) << "message: " << msg << "\nmissing: " << n;
    }
}

}  // namespace tp_test
