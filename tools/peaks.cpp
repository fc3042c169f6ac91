// `thinkproprio peaks`: this machine's measured compute and bandwidth peaks (kernels/peak.h), per thread count: the
// denominators of the roofline columns of `make bench-compare`.
#include <cstdio>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "kernels/kernels.h"
#include "kernels/peak.h"
#include "tools/command.h"

namespace {

int peaks_main(int argc, char** argv) {
    CLI::App app("Measure f32 FMA, bf16 and int8 dot-product peaks and read bandwidth with small kernels of our own.",
                 "thinkproprio peaks");
    std::string threads_text = "1," + std::to_string(std::max(1u, std::thread::hardware_concurrency()));
    double seconds = 0.2;
    int repeats = 3;
    int read_mib = 512;
    bool json = false;
    app.add_option("--threads", threads_text, "comma-separated thread counts (default 1,<cores>)");
    app.add_option("--seconds", seconds, "seconds per compute run (default 0.2)")->check(CLI::Range(0.01, 10.0));
    app.add_option("--repeats", repeats, "runs per measurement, the best is kept (default 3)")->check(CLI::Range(1, 100));
    app.add_option("--read-mib", read_mib, "buffer for the read-bandwidth loop (default 512 MiB)")->check(CLI::Range(16, 16384));
    app.add_flag("--json", json, "print one JSON object");
    tp_cli::parse_or_exit(app, argc, argv);
    std::vector<int> counts;
    std::stringstream ss(threads_text);
    std::string item;
    while (std::getline(ss, item, ',')) {
        char* end = nullptr;
        const long v = std::strtol(item.c_str(), &end, 10);
        if (item.empty() || *end != '\0' || v < 1 || v > 256) {
            std::fprintf(stderr, "thinkproprio peaks: --threads: '%s' is not a count between 1 and 256 (see --help)\n",
                         item.c_str());
            return 2;
        }
        counts.push_back(static_cast<int>(v));
    }
    nlohmann::json out;
    out["cpu_flags"] = tp::cpu_features().describe();
    for (int t : counts) {
        tp::ThreadPool pool(t);
        const tp::PeakResult f = tp::peak_f32_fma(pool, seconds, repeats);
        const tp::PeakResult b = tp::peak_bf16_dot(pool, seconds, repeats);
        const tp::PeakResult i = tp::peak_int8_dot(pool, seconds, repeats);
        const tp::PeakResult r = tp::peak_read_bandwidth(pool, size_t(read_mib) << 20, repeats);
        out["results"].push_back({{"threads", t},
                                  {"f32_fma_gflops", f.per_second * 1e-9}, {"f32_kernel", f.kernel},
                                  {"bf16_dot_gflops", b.per_second * 1e-9}, {"bf16_kernel", b.kernel},
                                  {"int8_dot_gops", i.per_second * 1e-9}, {"int8_kernel", i.kernel},
                                  {"read_gbps", r.per_second * 1e-9}, {"read_kernel", r.kernel}});
    }
    if (json) {
        std::printf("%s\n", out.dump().c_str());
        return 0;
    }
    std::printf("CPU flags: %s\n", out["cpu_flags"].get<std::string>().c_str());
    std::printf("threads   f32 FMA GFLOP/s   bf16 dot GFLOP/s   int8 dot GOP/s   read GB/s\n");
    for (const auto& row : out["results"])
        std::printf("%7d %17.1f %18.1f %16.1f %11.1f\n", row["threads"].get<int>(), row["f32_fma_gflops"].get<double>(),
                    row["bf16_dot_gflops"].get<double>(), row["int8_dot_gops"].get<double>(),
                    row["read_gbps"].get<double>());
    const auto& last = out["results"].back();
    std::printf("kernels: %s; %s; %s; %s (best of %d runs of ~%.2f s; %d MiB read buffer)\n",
                last["f32_kernel"].get<std::string>().c_str(), last["bf16_kernel"].get<std::string>().c_str(),
                last["int8_kernel"].get<std::string>().c_str(), last["read_kernel"].get<std::string>().c_str(), repeats,
                seconds, read_mib);
    return 0;
}

tp_cli::Command cmd("peaks", "measure this machine's f32 / bf16 / int8 compute peaks and read bandwidth", &peaks_main);

}  // namespace
