// Sampler spec strings: parsing (strict, every error names the spec and what is allowed) and canonical text.
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "base/error.h"
#include "runtime/samplers/sampler.h"

namespace tp {
namespace {

constexpr int kMaxSteps = 100000;

struct MethodName {
    const char* name;
    SamplerMethod method;
};
const MethodName kMethods[] = {
    {"euler", SamplerMethod::Euler},          {"heun", SamplerMethod::Heun},
    {"midpoint", SamplerMethod::Midpoint},    {"rk4", SamplerMethod::Rk4},
    {"cvode-adams", SamplerMethod::CvodeAdams}, {"cvode-bdf", SamplerMethod::CvodeBdf},
    {"arkode-erk", SamplerMethod::ArkodeErk}, {"arkode-fixed", SamplerMethod::ArkodeFixed},
};

const char* method_name(SamplerMethod m) {
    for (const auto& e : kMethods)
        if (e.method == m) return e.name;
    return "default";
}

std::vector<std::string> split(const std::string& s, char sep) {
    std::vector<std::string> out;
    size_t pos = 0;
    while (true) {
        const size_t next = s.find(sep, pos);
        out.push_back(s.substr(pos, next == std::string::npos ? std::string::npos : next - pos));
        if (next == std::string::npos) return out;
        pos = next + 1;
    }
}

[[noreturn]] void bad_spec(const std::string& text, const std::string& what) {
    fail("sampler '", text, "': ", what, "; allowed: ", sampler_spec_help());
}

int parse_steps(const std::string& text, const std::string& item) {
    if (item.empty() || item.find_first_not_of("0123456789") != std::string::npos)
        bad_spec(text, "the step count '" + item + "' is not a whole number");
    errno = 0;
    const long v = std::strtol(item.c_str(), nullptr, 10);
    if (errno != 0 || v < 1 || v > kMaxSteps)
        bad_spec(text, "the step count " + item + " is outside 1.." + std::to_string(kMaxSteps));
    return static_cast<int>(v);
}

double parse_tolerance(const std::string& text, const std::string& item, const char* which) {
    char* end = nullptr;
    errno = 0;
    const double v = item.empty() ? NAN : std::strtod(item.c_str(), &end);
    if (item.empty() || *end != '\0' || errno != 0 || !std::isfinite(v))
        bad_spec(text, std::string(which) + " '" + item + "' is not a number");
    if (!(v > 0)) bad_spec(text, std::string(which) + " " + item + " must be > 0");
    if (v >= 1) bad_spec(text, std::string(which) + " " + item + " must be < 1");
    return v;
}

// "1e-08" -> "1e-8": up to 15 significant digits (what a user types round-trips), no padded exponent.
std::string number_text(double v) {
    char buf[40];
    for (int prec = 1; prec <= 15; ++prec) {
        std::snprintf(buf, sizeof buf, "%.*g", prec, v);
        if (std::strtod(buf, nullptr) == v) break;
    }
    std::string s = buf;
    const size_t e = s.find("e-0");
    if (e != std::string::npos) s.erase(e + 2, 1);
    const size_t p = s.find("e+0");
    if (p != std::string::npos) s.erase(p + 2, 1);
    return s;
}

}  // namespace

bool SamplerSpec::is_sundials() const {
    return method == SamplerMethod::CvodeAdams || method == SamplerMethod::CvodeBdf ||
           method == SamplerMethod::ArkodeErk || method == SamplerMethod::ArkodeFixed;
}

bool SamplerSpec::operator==(const SamplerSpec& o) const {
    return method == o.method && steps == o.steps && rtol == o.rtol && atol == o.atol && table == o.table;
}

const std::vector<std::string>& sampler_table_names() {
    // SUNDIALS 6.4.1's built-in explicit tables (arkode_butcher_erk.h), loaded by name with the ARKODE_ prefix.
    static const std::vector<std::string> names = {
        "HEUN_EULER_2_1_2",     "BOGACKI_SHAMPINE_4_2_3", "ARK324L2SA_ERK_4_2_3", "ZONNEVELD_5_3_4",
        "ARK436L2SA_ERK_6_3_4", "SAYFY_ABURUB_6_3_4",     "CASH_KARP_6_4_5",      "FEHLBERG_6_4_5",
        "DORMAND_PRINCE_7_4_5", "ARK548L2SA_ERK_8_4_5",   "VERNER_8_5_6",         "FEHLBERG_13_7_8",
        "KNOTH_WOLKE_3_3",      "ARK437L2SA_ERK_7_3_4",   "ARK548L2SAb_ERK_8_4_5"};
    return names;
}

const char* sampler_spec_help() {
    return "euler:N, heun:N, midpoint:N, rk4:N (N = 1..100000 steps); cvode-adams:RTOL[:ATOL], "
           "cvode-bdf:RTOL[:ATOL], arkode-erk:RTOL[:ATOL] (0 < RTOL, ATOL < 1; ATOL defaults to RTOL/100); "
           "arkode-fixed:TABLE:N (TABLE a SUNDIALS explicit table such as ZONNEVELD_5_3_4 or DORMAND_PRINCE_7_4_5)";
}

SamplerSpec parse_sampler_spec(const std::string& text) {
    const std::vector<std::string> parts = split(text, ':');
    SamplerSpec s;
    bool known = false;
    for (const auto& e : kMethods)
        if (parts[0] == e.name) {
            s.method = e.method;
            known = true;
        }
    if (!known) bad_spec(text, parts[0].empty() ? "no method name" : "unknown method '" + parts[0] + "'");
    switch (s.method) {
        case SamplerMethod::Euler:
        case SamplerMethod::Heun:
        case SamplerMethod::Midpoint:
        case SamplerMethod::Rk4:
            if (parts.size() != 2) bad_spec(text, parts[0] + " takes one field, the step count (" + parts[0] + ":N)");
            s.steps = parse_steps(text, parts[1]);
            break;
        case SamplerMethod::CvodeAdams:
        case SamplerMethod::CvodeBdf:
        case SamplerMethod::ArkodeErk:
            if (parts.size() != 2 && parts.size() != 3)
                bad_spec(text, parts[0] + " takes a relative and optionally an absolute tolerance (" + parts[0] +
                                   ":RTOL[:ATOL])");
            s.rtol = parse_tolerance(text, parts[1], "RTOL");
            s.atol = parts.size() == 3 ? parse_tolerance(text, parts[2], "ATOL") : s.rtol * 1e-2;
            break;
        case SamplerMethod::ArkodeFixed: {
            if (parts.size() != 3) bad_spec(text, "arkode-fixed takes a table name and a step count (arkode-fixed:TABLE:N)");
            std::string table = parts[1];
            if (table.rfind("ARKODE_", 0) == 0) table = table.substr(7);
            bool found = false;
            for (const auto& n : sampler_table_names()) found = found || n == table;
            if (!found) {
                std::string list;
                for (const auto& n : sampler_table_names()) list += (list.empty() ? "" : ", ") + n;
                fail("sampler '", text, "': unknown Butcher table '", parts[1], "'; arkode-fixed accepts ", list);
            }
            s.table = table;
            s.steps = parse_steps(text, parts[2]);
            break;
        }
        case SamplerMethod::ModelDefault: break;
    }
    return s;
}

std::string sampler_spec_string(const SamplerSpec& s) {
    const std::string name = method_name(s.method);
    switch (s.method) {
        case SamplerMethod::ModelDefault: return "default";
        case SamplerMethod::Euler:
        case SamplerMethod::Heun:
        case SamplerMethod::Midpoint:
        case SamplerMethod::Rk4: return name + ":" + std::to_string(s.steps);
        case SamplerMethod::ArkodeFixed: return name + ":" + s.table + ":" + std::to_string(s.steps);
        default: return name + ":" + number_text(s.rtol) + ":" + number_text(s.atol);
    }
}

SamplerSpec resolve_sampler_spec(const SamplerSpec& spec, int default_steps) {
    if (spec.method != SamplerMethod::ModelDefault) return spec;
    SamplerSpec s;
    s.method = SamplerMethod::Euler;
    s.steps = default_steps;
    return s;
}

}  // namespace tp
