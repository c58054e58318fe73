# Build the example FSW: `make` (binary here) or `make O=/some/dir`.
CC ?= cc
CFLAGS ?= -O2 -std=c11 -D_DEFAULT_SOURCE -Wall -Wextra -Werror
O ?= .

$(O)/minimal_fsw: minimal_fsw.c
	$(CC) $(CFLAGS) -o $@ $< -lm

clean:
	rm -f $(O)/minimal_fsw

.PHONY: clean
