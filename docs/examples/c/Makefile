# Build the stand-alone table checker against libhdf5 (apt-get install libhdf5-dev).
# h5cc adds the HDF5 include and library paths; CC=cc with pkg-config works as well.
# It compiles warning-free with these flags (the test suite builds it with -Werror too, and
# once more with SANITIZE="-fsanitize=address,undefined").
CC = h5cc
CFLAGS = -O2 -g -Wall -Wextra -Wpedantic -std=c99
SANITIZE =

h3table_check: h3table_check.c
	$(CC) $(CFLAGS) $(SANITIZE) -o $@ $< -lm

check: h3table_check
	./h3table_check $(TABLE)

clean:
	rm -f h3table_check

.PHONY: check clean
