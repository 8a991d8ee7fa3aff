# Build the stand-alone table checker against libhdf5 (apt-get install libhdf5-dev).
# h5cc adds the HDF5 include and library paths; CC=cc with pkg-config works as well.
CC = h5cc
CFLAGS = -O2 -Wall -Wextra -std=c99

h3table_check: h3table_check.c
	$(CC) $(CFLAGS) -o $@ $< -lm

check: h3table_check
	./h3table_check $(TABLE)

clean:
	rm -f h3table_check

.PHONY: check clean
