/* alloc_count.c -- count heap calls of the statically linked code (TK_COUNT_ALLOCS).
 *
 * Linked with -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=posix_memalign,--wrap=free (GNU ld,
 * lld), every call
 * of these functions from the program's own objects (solver, kernels, planner, example) goes through
 * the counters below; main.c reads tk_heap_calls() around tk_planner_solve. Calls made inside the C
 * library itself are not seen (run the example under valgrind for those).
 */
#include <stddef.h>

void *__real_malloc(size_t size);
void *__real_calloc(size_t n, size_t size);
void *__real_realloc(void *ptr, size_t size);
int __real_posix_memalign(void **ptr, size_t alignment, size_t size);
void __real_free(void *ptr);

void *__wrap_malloc(size_t size);
void *__wrap_calloc(size_t n, size_t size);
void *__wrap_realloc(void *ptr, size_t size);
int __wrap_posix_memalign(void **ptr, size_t alignment, size_t size);
void __wrap_free(void *ptr);
long tk_heap_calls(void);

static long calls;

void *__wrap_malloc(size_t size)
{
    ++calls;
    return __real_malloc(size);
}

void *__wrap_calloc(size_t n, size_t size)
{
    ++calls;
    return __real_calloc(n, size);
}

void *__wrap_realloc(void *ptr, size_t size)
{
    ++calls;
    return __real_realloc(ptr, size);
}

int __wrap_posix_memalign(void **ptr, size_t alignment, size_t size)
{
    ++calls;
    return __real_posix_memalign(ptr, alignment, size);
}

void __wrap_free(void *ptr)
{
    ++calls;
    __real_free(ptr);
}

long tk_heap_calls(void) { return calls; }
