/* glue_log for the native libraries that call a model.c without the FMI glue (observer/log_run.c,
 * plant2dof/step_run.c): the model's message goes into the caller's buffer, set by native_log_to. */
#include <stdarg.h>
#include <stdio.h>

#include "glue.h"

/* per thread: whole-log runs of several observers or batch parts go side by side in threads (nsomo_cosim.fmu.native),
 * each with its own buffer */
#if defined(_MSC_VER)
#define NSOMO_THREAD_LOCAL __declspec(thread)
#else
#define NSOMO_THREAD_LOCAL __thread
#endif
static NSOMO_THREAD_LOCAL char *msg_buf;
static NSOMO_THREAD_LOCAL long msg_len;

void native_log_to(char *buf, long len) {
    msg_buf = buf;
    msg_len = len;
    if (buf && len > 0) buf[0] = '\0';
}

void glue_log(ModelInstance *m, fmi2Status status, const char *category, const char *fmt, ...) {
    (void)m; (void)status; (void)category;
    if (!msg_buf || msg_len <= 0) return;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg_buf, (size_t)msg_len, fmt, ap);
    va_end(ap);
}
