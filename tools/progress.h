// A progress bar with ETA on stderr for the episode tools. On a terminal it redraws one line
// ("replay toy-5001 [#######.............]  12/34  35%  0.41 s/step  ETA 0:09"); otherwise (a log file, a test) it
// prints that line at every 10 % and at the end, so logs stay short. The ETA is the mean time per step so far times
// the steps left.
#pragma once
#include <chrono>
#include <cstdio>
#include <string>

#include <unistd.h>

namespace tp_cli {

class ProgressBar {
public:
    ProgressBar(std::string label, int total, bool enabled)
        : label_(std::move(label)), total_(total), enabled_(enabled && total > 0), tty_(isatty(2) == 1),
          start_(std::chrono::steady_clock::now()) {}

    // done: steps finished in this run (steps skipped by --resume are not counted, so the ETA stays honest).
    void update(int done) {
        if (!enabled_) return;
        const int decile = done * 10 / total_;
        if (!tty_ && decile == last_decile_ && done != total_) return;
        last_decile_ = decile;
        const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
        const double per_step = done > 0 ? elapsed / done : 0.0;
        const int eta = static_cast<int>(per_step * (total_ - done) + 0.5);
        constexpr int kWidth = 20;
        const int filled = done * kWidth / total_;
        std::string bar(static_cast<size_t>(filled), '#');
        bar.append(static_cast<size_t>(kWidth - filled), '.');
        std::fprintf(stderr, "%s%s [%s] %3d/%d %3d%%  %.2f s/step  ETA %d:%02d%s", tty_ ? "\r" : "", label_.c_str(),
                     bar.c_str(), done, total_, done * 100 / total_, per_step, eta / 60, eta % 60,
                     tty_ && done != total_ ? "" : "\n");
        std::fflush(stderr);
    }

private:
    std::string label_;
    int total_;
    bool enabled_, tty_;
    int last_decile_ = -1;
    std::chrono::steady_clock::time_point start_;
};

}  // namespace tp_cli
