/* Host side of the FMI 2.0 variadic logger (fmi2CallbackLogger).
 *
 * Rust cannot define C-variadic functions on stable, so an FMU importer needs this shim: it formats
 * the message with vsnprintf (as FMI requires of a host) and forwards the finished string to a Rust
 * sink. The componentEnvironment handed to the FMU points to a homeostat_log_env, so no global state
 * is needed and every instance can have its own sink. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

typedef void (*homeostat_log_sink)(void *user, const char *instance_name, int status,
                                   const char *category, const char *message);

typedef struct {
    homeostat_log_sink sink;
    void *user;
} homeostat_log_env;

void homeostat_host_logger(void *component_environment, const char *instance_name, int status,
                           const char *category, const char *message, ...) {
    homeostat_log_env *env = (homeostat_log_env *)component_environment;
    if (env == NULL || env->sink == NULL) return;
    if (message == NULL) {
        env->sink(env->user, instance_name, status, category, "");
        return;
    }
    char small[1024];
    va_list args;
    va_start(args, message);
    int n = vsnprintf(small, sizeof small, message, args);
    va_end(args);
    if (n < 0) {
        env->sink(env->user, instance_name, status, category, "(logger: unformattable message)");
        return;
    }
    if ((size_t)n < sizeof small) {
        env->sink(env->user, instance_name, status, category, small);
        return;
    }
    char *big = (char *)malloc((size_t)n + 1);
    if (big == NULL) {
        env->sink(env->user, instance_name, status, category, small);
        return;
    }
    va_start(args, message);
    vsnprintf(big, (size_t)n + 1, message, args);
    va_end(args);
    env->sink(env->user, instance_name, status, category, big);
    free(big);
}
