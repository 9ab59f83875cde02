# The C core: every core/*.c goes into one shared library, loaded by pipeline/_core.py through cffi
# (the raster is raster.c -> raster_tiles.c -> raster_render.c, over levels.c, table.c,
# quadrature.c, kernel.c and gauss_legendre.c; docs/architecture.md draws the units).
#   make -C core            -> core/build/libgaepsi.so        (-O3, OpenMP)
#   make -C core sanitize   -> core/build/asan/libgaepsi.so   (ASan + UBSan, -O1 -g, portable:
#                              the scalar paths) and core/build/asan-v3/libgaepsi.so (the same
#                              with -march=x86-64-v3: the AVX2 paths)
# Select a sanitizer build at run time with GAEPSI_CORE=asan or asan-v3 (see pipeline/_core.py).
# -march=x86-64-v3 (AVX2, Haswell 2013 / Zen 1 on) vectorises the raster table scheme; for an
# older CPU build with `CFLAGS="-O3 -march=x86-64-v2 -fno-math-errno" make -C core` (scalar
# path, bit-identical results; ~6x slower raster, its fma() being software without FMA units;
# the portable sanitizer build takes that path, the asan-v3 one the AVX2 paths).
CC      ?= cc
WARN    := -Wall -Wextra -Wshadow -Wno-unused-parameter
CFLAGS  ?= -O3 -march=x86-64-v3 -fno-math-errno
CFLAGS  += -std=c11 -fPIC -fopenmp $(WARN) -D_POSIX_C_SOURCE=200809L
LDLIBS  := -lm -fopenmp
SRC     := $(wildcard *.c)
HDR     := $(wildcard *.h)
OBJ     := $(SRC:%.c=build/%.o)
AOBJ    := $(SRC:%.c=build/asan/%.o)
VOBJ    := $(SRC:%.c=build/asan-v3/%.o)
SAN     := -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=undefined

all: build/libgaepsi.so
sanitize: build/asan/libgaepsi.so build/asan-v3/libgaepsi.so

build/%.o: %.c $(HDR) | build
	$(CC) $(CFLAGS) -c $< -o $@
build/libgaepsi.so: $(OBJ)
	$(CC) -shared -o $@.tmp $^ $(LDLIBS) && mv $@.tmp $@

build/asan/%.o: %.c $(HDR) | build/asan
	$(CC) -std=c11 -fPIC -fopenmp $(WARN) -D_POSIX_C_SOURCE=200809L $(SAN) -c $< -o $@
build/asan/libgaepsi.so: $(AOBJ)
	$(CC) -shared $(SAN) -o $@.tmp $^ $(LDLIBS) && mv $@.tmp $@

build/asan-v3/%.o: %.c $(HDR) | build/asan-v3
	$(CC) -std=c11 -fPIC -fopenmp $(WARN) -D_POSIX_C_SOURCE=200809L -march=x86-64-v3 \
	  -fno-math-errno $(SAN) -c $< -o $@
build/asan-v3/libgaepsi.so: $(VOBJ)
	$(CC) -shared $(SAN) -o $@.tmp $^ $(LDLIBS) && mv $@.tmp $@

build build/asan build/asan-v3:
	mkdir -p $@
clean:
	rm -rf build
.PHONY: all sanitize clean
