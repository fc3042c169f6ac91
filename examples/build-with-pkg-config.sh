#!/bin/sh
# examples/predict.c built with a C compiler and pkg-config only (for a prefix outside the default search path:
# export PKG_CONFIG_PATH=PREFIX/lib/pkgconfig, and LD_LIBRARY_PATH=PREFIX/lib to run it).
set -e
cc -std=c99 -O2 predict.c $(pkg-config --cflags --libs thinkproprio) -o predict
