/* A private copy of ${step_file}.c: static entry points (inlined where they are called) and
 * internal symbols renamed (this file links beside a separately compiled ${step_file}.c). Its
 * entry points, static here and not all called, are why the include is wrapped. The header after
 * the file: a declaration without a storage class after a static definition keeps internal
 * linkage (C99 6.2.2). */
#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-function"
#endif
#define CASADI_SYMBOL_EXPORT static
#define CASADI_CODEGEN_PREFIX
#define CODEGEN_PREFIX ${prefix}
#include "${step_file}.c"
#include "${step_file}.h"
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
