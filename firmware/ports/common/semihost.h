/* ARM semihosting (QEMU -semihosting-config enable=on,target=native): exit with a code, print,
 * read the command line. Only for the QEMU port; a board without a debugger would hang on bkpt. */
#ifndef RIG_SEMIHOST_H
#define RIG_SEMIHOST_H

#include <stddef.h>
#include <stdint.h>

static inline uint32_t semihost_call(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

/* SYS_EXIT_EXTENDED: QEMU exits with `code`. */
static inline void semihost_exit(uint32_t code)
{
    uint32_t block[2] = {0x20026u /* ADP_Stopped_ApplicationExit */, code};
    for (;;) {
        (void)semihost_call(0x20u, block);
    }
}

/* SYS_WRITE0: a NUL-terminated string to QEMU's stderr/stdout. */
static inline void semihost_puts(const char *s)
{
    (void)semihost_call(0x04u, s);
}

/* SYS_GET_CMDLINE into buf; returns its length, 0 if none. */
static inline size_t semihost_cmdline(char *buf, size_t cap)
{
    uint32_t block[2] = {(uint32_t)(uintptr_t)buf, (uint32_t)cap};
    if (semihost_call(0x15u, block) != 0u) {
        return 0;
    }
    return block[1];
}

#endif
