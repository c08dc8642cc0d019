# Build and run the C example against the code written by `huxley-casadi export`.
#
#   make                 export (virtual animal 1, dxi = 0.25 h) into build/, then compile
#   make run             ... and evaluate the residual and its Jacobian at the export's
#                        rest state (build/export/example_input.txt)
#   make EXPORT=DIR      use an existing export directory instead
#
# The generated huxley.c is compiled into the program directly (no shared library and no
# CasADi needed at run time); it needs C99 (erf, expm1) and the maths library.

EXPORT ?= build/export
GEN     = $(EXPORT)/parametric
ifeq ($(origin CC),default)
CC      = gcc
endif
CFLAGS ?= -std=c99 -Wall -Werror -O2
HUXLEY ?= huxley-casadi

all: build/huxley_example

$(GEN)/huxley.c $(GEN)/huxley.h:
	$(HUXLEY) export --virtual 1 --dxi 0.25 --no-compile --out $(EXPORT)

build/huxley_example: huxley_example.c $(GEN)/huxley.c $(GEN)/huxley.h
	@mkdir -p build
	$(CC) $(CFLAGS) -I$(GEN) -o $@ huxley_example.c $(GEN)/huxley.c -lm

run: build/huxley_example
	./build/huxley_example $(EXPORT)/example_input.txt

clean:
	rm -rf build

.PHONY: all run clean
