/* A crash inside an FMU named in one line.
 *
 * A segmentation fault, bus error, abort, floating-point trap or illegal instruction (SIGSEGV, SIGBUS, SIGABRT,
 * SIGFPE, SIGILL) inside an FMU the master called prints one line on stderr,
 *
 *     <prefix>the FMU crashed (SIGSEGV, segmentation fault) in fmi2DoStep of plant_7 (/path/Plant.fmu) at t=0.052 s
 *
 * and the process then ends by that signal: the action that was there before (Python's faulthandler, when it was
 * enabled: its traceback follows the line) is put back and called, then the default action is restored and the
 * signal raised again, so that the exit status says it and a core is dumped where the system dumps one. A signal
 * outside an FMU call goes the same way without a line.
 *
 * What the handler reads was prepared before the run: the breadcrumb (crash.h's CdlCrumb, the master's one store
 * before each FMI call: the compiled loop's op and point, or the call the Python side makes), the names of the
 * instances, their FMU files and the FMI functions (copied here when the master makes them, crash.py), and the
 * compiled loop's tables (CdlCrashPlan, made when its plan is compiled). The handler runs on an alternate signal
 * stack (a stack overflow is caught too), calls only write(2), sigaction, sigprocmask and raise, and formats its
 * numbers itself.
 *
 * Linux and other POSIX systems; elsewhere (Windows) nothing is installed and cdl_crash_install says so.
 */
#if !defined(_WIN32)
#define _XOPEN_SOURCE 700 /* sigaction, sigaltstack, SA_ONSTACK, siginfo_t */
#endif
#include <errno.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "crash.h"

#if defined(_WIN32)
#define CDL_EXPORT __declspec(dllexport)
#else
#include <signal.h>
#include <unistd.h>
#define CDL_EXPORT __attribute__((visibility("default")))
#endif

/* ------------------------------------------------------------------ what the handler reads */
static CdlCrumb* g_crumb;          /* crash.py's breadcrumb */
static char* g_prefix;             /* the line's beginning ("cdl-cosim: error: ") */
typedef struct {
    char* name;   /* NULL: none given */
    int64_t file; /* its FMU file's index */
} Name;
static Name* g_names;              /* by instance id */
static int64_t g_n_names;
static char** g_files;             /* FMU file index -> its path */
static int64_t g_n_files;
static char* g_functions[CDL_CRASH_FUNCTIONS]; /* function index -> its FMI name */

static char* copy(const char* s) {
    size_t n = strlen(s) + 1;
    char* d = malloc(n);
    if (d) memcpy(d, s, n);
    return d;
}

/* room for index i in a table of n entries (the table and its count grown, zeroed), 0 when out of memory */
static int grow(void** table, int64_t* n, int64_t i, size_t size) {
    if (i < *n) return 1;
    int64_t cap = *n ? *n : 256;
    while (cap <= i) cap *= 2;
    char* grown = realloc(*table, (size_t)cap * size);
    if (!grown) return 0;
    memset(grown + (size_t)*n * size, 0, (size_t)(cap - *n) * size);
    *table = grown;
    *n = cap;
    return 1;
}

/* Instance `id` is `name`, of FMU file `file` (cdl_crash_file); 0 when out of memory. */
CDL_EXPORT int64_t cdl_crash_name(int64_t id, const char* name, int64_t file) {
    if (id < 0 || !name || !grow((void**)&g_names, &g_n_names, id, sizeof *g_names)) return 0;
    char* s = copy(name);
    if (!s) return 0;
    free(g_names[id].name);
    g_names[id].name = s;
    g_names[id].file = file;
    return 1;
}

/* FMU file `index` is at `path`; 0 when out of memory. */
CDL_EXPORT int64_t cdl_crash_file(int64_t index, const char* path) {
    if (index < 0 || !path || !grow((void**)&g_files, &g_n_files, index, sizeof *g_files)) return 0;
    char* s = copy(path);
    if (!s) return 0;
    free(g_files[index]);
    g_files[index] = s;
    return 1;
}

/* FMI function `index` is `name`; 0 when out of memory or out of range. */
CDL_EXPORT int64_t cdl_crash_function(int64_t index, const char* name) {
    if (index < 0 || index >= CDL_CRASH_FUNCTIONS || !name) return 0;
    char* s = copy(name);
    if (!s) return 0;
    free(g_functions[index]);
    g_functions[index] = s;
    return 1;
}

/* ------------------------------------------------------------------ the line, formatted here (no printf) */
typedef struct {
    char* p;
    size_t n, cap;
} Line;

static void put(Line* l, const char* s) {
    while (s && *s && l->n + 1 < l->cap) l->p[l->n++] = *s++;
}

static void put_uint(Line* l, uint64_t v, int min_digits) {
    char d[24];
    int k = 0;
    do {
        d[k++] = (char)('0' + v % 10);
        v /= 10;
    } while (v && k < 24);
    while (k < min_digits && k < 24) d[k++] = '0';
    char out[25];
    int j = 0;
    while (k > 0) out[j++] = d[--k];
    out[j] = 0;
    put(l, out);
}

/* t in seconds, to the nanosecond, without trailing zeros (0.052, 200, 1.5) */
static void put_time(Line* l, double t) {
    if (t != t) { put(l, "nan"); return; }
    if (t < 0) { put(l, "-"); t = -t; }
    if (t >= 1.8e19) { put(l, "inf"); return; }
    if (t >= 1.8e10) { put_uint(l, (uint64_t)t, 1); return; }
    uint64_t ns = (uint64_t)(t * 1e9 + 0.5);
    put_uint(l, ns / 1000000000u, 1);
    uint64_t frac = ns % 1000000000u;
    if (!frac) return;
    int digits = 9;
    while (frac % 10 == 0) { frac /= 10; digits--; }
    put(l, ".");
    put_uint(l, frac, digits);
}

static const char* signal_text(int sig) {
#if !defined(_WIN32)
    switch (sig) {
        case SIGSEGV: return "SIGSEGV, segmentation fault";
        case SIGBUS: return "SIGBUS, bus error";
        case SIGABRT: return "SIGABRT, abort";
        case SIGFPE: return "SIGFPE, floating-point exception";
        case SIGILL: return "SIGILL, illegal instruction";
        default: break;
    }
#endif
    (void)sig;
    return "a fatal signal";
}

/* "in FN of NAME (FILE)" for a call's code (CdlCrumb.call) */
static void put_call(Line* l, int64_t code) {
    int64_t fn = (code - 1) % CDL_CRASH_FUNCTIONS, id = (code - 1) / CDL_CRASH_FUNCTIONS;
    put(l, " in ");
    put(l, g_functions[fn] ? g_functions[fn] : "an FMI function");
    put(l, " of ");
    const char* name = id < g_n_names ? g_names[id].name : NULL;
    put(l, name ? name : "an instance the master did not name");
    int64_t file = name ? g_names[id].file : -1;
    if (file >= 0 && file < g_n_files && g_files[file]) {
        put(l, " (");
        put(l, g_files[file]);
        put(l, ")");
    }
}

/* The line for a signal, from the breadcrumb: its length (0: no FMU call and no compiled loop under way, no line). */
static size_t crash_line(int sig, char* buf, size_t cap) {
    Line l = {buf, 0, cap};
    const CdlCrumb* c = g_crumb;
    if (!c || cap < 2) return 0;
    int64_t code = 0, k = c->k;
    const CdlCrashPlan* plan = c->plan;
    int in_loop = 0;
    if (plan && c->op) { /* the compiled loop: the op under way, named from its plan's tables */
        int64_t at = ((const char*)c->op - (const char*)plan->ops) / (plan->op_size ? plan->op_size : 1);
        if (at >= 0 && at < plan->n_ops) {
            in_loop = 1;
            code = plan->site[at];
            if (at >= plan->step_first && at < plan->step_first + plan->step_n) k -= 1; /* the step from t_{k-1} */
            if (code < 0) { /* an event of one instance: which of its calls */
                int64_t who = c->event_who, which = c->event_fn;
                int known = who >= 0 && who < plan->n_ids && which >= 0 && which < 3;
                int v = known && plan->fmi3 && plan->fmi3[who];
                code = known ? plan->ids[who] * CDL_CRASH_FUNCTIONS + plan->event_fn[v][which] + 1 : 0;
            }
        }
    }
    if (!in_loop) code = c->call;
    if (!code && !in_loop) return 0;
    put(&l, g_prefix ? g_prefix : "");
    put(&l, code ? "the FMU crashed (" : "the master crashed (");
    put(&l, signal_text(sig));
    put(&l, ")");
    if (code) put_call(&l, code);
    else put(&l, " in its compiled loop, outside any FMU call,");
    put(&l, " at t=");
    put_time(&l, (double)k * c->h);
    put(&l, " s");
    l.p[l.n++] = '\n';
    return l.n;
}

/* The line the handler would print for signal `sig` now, into buf (for the tests; not a signal context) */
CDL_EXPORT int64_t cdl_crash_line(int64_t sig, char* buf, int64_t cap) {
    return cap > 0 ? (int64_t)crash_line((int)sig, buf, (size_t)cap) : 0;
}

/* ------------------------------------------------------------------ the handler */
#if !defined(_WIN32)
static const int SIGNALS[] = {SIGSEGV, SIGBUS, SIGABRT, SIGFPE, SIGILL};
#define N_SIGNALS ((int)(sizeof SIGNALS / sizeof SIGNALS[0]))
static struct sigaction g_old[N_SIGNALS]; /* the actions before ours */
static int g_installed[N_SIGNALS];        /* ours was installed once */
static volatile sig_atomic_t g_reported;  /* the line is printed once */
enum { LINE_CAP = 4096, ALT_STACK = 1 << 17, ALT_STACK_MIN = 1 << 16 };

static void write_all(const char* p, size_t n) {
    while (n > 0) {
        ssize_t w = write(2, p, n);
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) return;
        p += w;
        n -= (size_t)w;
    }
}

static void on_crash(int sig, siginfo_t* info, void* context) {
    int saved = errno;
    int slot = 0;
    while (slot < N_SIGNALS && SIGNALS[slot] != sig) slot++;
    if (!g_reported) {
        g_reported = 1;
        char buf[LINE_CAP];
        size_t n = crash_line(sig, buf, sizeof buf);
        if (n) write_all(buf, n);
    }
    if (slot < N_SIGNALS) { /* the action before ours, back in place and called (faulthandler's traceback) */
        struct sigaction old = g_old[slot];
        sigaction(sig, &old, NULL);
        if (old.sa_flags & SA_SIGINFO) {
            if (old.sa_sigaction) old.sa_sigaction(sig, info, context);
        } else if (old.sa_handler == SIG_IGN && !(g_crumb && (g_crumb->call || g_crumb->op))) {
            errno = saved; /* ignored before us, and no FMU call: as if we were not there */
            return;
        } else if (old.sa_handler != SIG_DFL && old.sa_handler != SIG_IGN) {
            old.sa_handler(sig);
        }
    }
    /* end by the signal: its default action, raised again with the signal unblocked */
    struct sigaction dfl;
    memset(&dfl, 0, sizeof dfl);
    dfl.sa_handler = SIG_DFL;
    sigemptyset(&dfl.sa_mask);
    sigaction(sig, &dfl, NULL);
    sigset_t set;
    sigemptyset(&set);
    sigaddset(&set, sig);
    sigprocmask(SIG_UNBLOCK, &set, NULL);
    raise(sig);
    errno = saved;
}

/* an alternate signal stack for the calling thread, unless it has one large enough (faulthandler's may be small) */
static int alt_stack(void) {
    stack_t cur;
    if (sigaltstack(NULL, &cur) == 0 && !(cur.ss_flags & SS_DISABLE) && cur.ss_size >= ALT_STACK_MIN) return 1;
    stack_t st;
    memset(&st, 0, sizeof st);
    st.ss_sp = malloc(ALT_STACK);
    st.ss_size = ALT_STACK;
    if (!st.ss_sp) return 0;
    if (sigaltstack(&st, NULL) != 0) {
        free(st.ss_sp);
        return 0;
    }
    return 1; /* kept for the thread's life (a thread's stack is never given back here) */
}
#endif

/* Whether the action of signal `sig` is ours now (1), another (0); -1 when it is not one of ours to handle */
CDL_EXPORT int64_t cdl_crash_installed(int64_t sig) {
#if defined(_WIN32)
    (void)sig;
    return -1;
#else
    for (int i = 0; i < N_SIGNALS; i++)
        if (SIGNALS[i] == sig) {
            struct sigaction cur;
            if (sigaction(SIGNALS[i], NULL, &cur) != 0) return -1;
            return (cur.sa_flags & SA_SIGINFO) && cur.sa_sigaction == on_crash;
        }
    return -1;
#endif
}

/* The handler for the five signals, over `crumb`, with the line starting with `prefix`, chaining to the action it
 * replaces (Python's faulthandler, when it was enabled first); the calling thread gets an alternate stack. Again
 * (once per run's set-up): the calling thread's stack checked, and ours put back where the default action replaced
 * it (faulthandler.disable() restores what it found), but never over a handler installed after ours (a library that
 * handles its own faults, a JVM's, stays in front). 1 when installed, 0 where it cannot be (Windows; out of memory),
 * -1 when a signal's handler could not be set. */
CDL_EXPORT int64_t cdl_crash_install(CdlCrumb* crumb, const char* prefix) {
#if defined(_WIN32)
    (void)crumb;
    (void)prefix;
    return 0;
#else
    if (!crumb || !prefix) return 0;
    if (!g_prefix || strcmp(g_prefix, prefix) != 0) {
        char* p = copy(prefix);
        if (!p) return 0;
        char* old = g_prefix;
        g_prefix = p;
        free(old);
    }
    g_crumb = crumb;
    if (!alt_stack()) return 0;
    for (int i = 0; i < N_SIGNALS; i++) {
        struct sigaction cur;
        if (sigaction(SIGNALS[i], NULL, &cur) != 0) return -1;
        if ((cur.sa_flags & SA_SIGINFO) && cur.sa_sigaction == on_crash) continue;
        if (g_installed[i] && ((cur.sa_flags & SA_SIGINFO) || cur.sa_handler != SIG_DFL)) continue;
        struct sigaction act;
        memset(&act, 0, sizeof act);
        act.sa_sigaction = on_crash;
        act.sa_flags = SA_SIGINFO | SA_ONSTACK;
        sigfillset(&act.sa_mask); /* nothing else runs before the line is out */
        g_old[i] = cur;
        if (sigaction(SIGNALS[i], &act, NULL) != 0) return -1;
        g_installed[i] = 1;
    }
    return 1;
#endif
}
