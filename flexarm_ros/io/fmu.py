"""FMI 2.0 co-simulation FMU of a linear plant (the ROM of sec. 2.3.3), compiled C, no Python.

:func:`export_fmu` writes ``<model>.fmu``: a zip with ``modelDescription.xml``, the generated C
source ``sources/<model>.c`` and the shared library ``binaries/linux64/<model>.so`` built with
the system C compiler (gcc). The matrices A, B, C, D are compiled into the source as constants;
the FMU needs nothing but the C library on the target (no Python, no OpenModelica).

Variables
---------
* inputs: one per plant input (``torque`` [N m] for the ROM), value references 0 … m-1,
  held constant over each communication step (zero-order hold);
* outputs: one per plant output (``motor_angle`` [rad], ``motor_velocity`` [rad/s],
  ``arm_acceleration`` [m/s^2] …), value references m … m+p-1, ``y = C x + D u`` at the current
  state and input (direct feedthrough declared in the model structure where D ≠ 0).

Integration
-----------
``fmi2DoStep(t, h)`` advances the state exactly for a held input:
``x ← e^{A h} x + ∫_0^h e^{A s} ds B u``. If ``h`` equals the ``sample_time`` given at export
(relative difference below 1e-12), the ZOH matrices computed here by
:func:`flexarm_ros.sim.discrete.zoh_discretise` (embedded with 17 significant digits) are used,
so the FMU reproduces :class:`~flexarm_ros.sim.discrete.DiscretePlant` to rounding; for any
other step size the C code computes the augmented exponential ``expm([[A, B], [0, 0]] h)``
(Van Loan) after a power-of-two diagonal balancing (LAPACK ``xGEBAL``; for the modal ROM it
lowers ``‖M‖₁`` from about 5e6 to about 80 at h = 1 ms, i.e. 8 instead of 24 squarings) by
scaling and squaring with a diagonal [6/6] Padé approximant (Golub & Van Loan, Matrix
Computations, 4th ed., Algorithm 9.3.1; truncation error below 1e-16 for
``‖M‖₁ ≤ 1/2``) and caches it for the next step of the same size.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from datetime import UTC, datetime
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from flexarm_ros.errors import ModelError
from flexarm_ros.model.plant import Plant
from flexarm_ros.sim.discrete import zoh_discretise

__all__ = ["FMU_PLATFORM", "export_fmu"]

#: The FMI platform tuple of the binaries built here.
FMU_PLATFORM = "linux64"


def _c_array(name: str, values: np.ndarray) -> str:
    flat = np.asarray(values, dtype=float).ravel()
    body = ", ".join(repr(float(v)) for v in flat) if flat.size else "0.0"
    return f"static const double {name}[{max(flat.size, 1)}] = {{{body}}};\n"


def _identifier(path: Path) -> str:
    ident = re.sub(r"\W", "_", path.stem)
    if not ident or ident[0].isdigit():
        ident = "m_" + ident
    return ident


_C_TEMPLATE = r"""/* FMI 2.0 co-simulation FMU of a linear state-space plant (flexarm_ros).
 * dx/dt = A x + B u, y = C x + D u; exact ZOH steps (see flexarm_ros/io/fmu.py). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define NX @NX@
#define NU @NU@
#define NY @NY@
#define NZ (NX + NU)
#define GUID "@GUID@"
static const double SAMPLE_TIME = @SAMPLE_TIME@; /* 0: no precomputed step */

@ARRAYS@
typedef struct {
    double x[NX + 1];
    double u[NU + 1];
    double time;
    double h;              /* step size of Phi, Gam (0: none) */
    double Phi[NX * NX + 1];
    double Gam[NX * NU + 1];
} State;

typedef struct {
    State s;
    const fmi2CallbackFunctions *cb;
    char name[128];
    int logging;
} Model;

static void logmsg(Model *m, fmi2Status status, const char *msg) {
    if (m && m->cb && m->cb->logger) {
        m->cb->logger(m->cb->componentEnvironment, m->name, status,
                      status == fmi2OK ? "info" : "error", "%s", msg);
    }
}

/* c = a b, all n x n row-major */
static void matmul(const double *a, const double *b, double *c, int n) {
    for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) {
            double s = 0.0;
            for (int k = 0; k < n; ++k) s += a[i * n + k] * b[k * n + j];
            c[i * n + j] = s;
        }
}

/* Solve a X = b in place (b := X), LU with partial pivoting; a and b n x n. */
static int solve(double *a, double *b, int n) {
    for (int k = 0; k < n; ++k) {
        int p = k;
        for (int i = k + 1; i < n; ++i)
            if (fabs(a[i * n + k]) > fabs(a[p * n + k])) p = i;
        if (a[p * n + k] == 0.0) return -1;
        if (p != k)
            for (int j = 0; j < n; ++j) {
                double t = a[k * n + j]; a[k * n + j] = a[p * n + j]; a[p * n + j] = t;
                t = b[k * n + j]; b[k * n + j] = b[p * n + j]; b[p * n + j] = t;
            }
        for (int i = k + 1; i < n; ++i) {
            double f = a[i * n + k] / a[k * n + k];
            if (f == 0.0) continue;
            for (int j = k; j < n; ++j) a[i * n + j] -= f * a[k * n + j];
            for (int j = 0; j < n; ++j) b[i * n + j] -= f * b[k * n + j];
        }
    }
    for (int k = n - 1; k >= 0; --k)
        for (int j = 0; j < n; ++j) {
            double s = b[k * n + j];
            for (int i = k + 1; i < n; ++i) s -= a[k * n + i] * b[i * n + j];
            b[k * n + j] = s / a[k * n + k];
        }
    return 0;
}

/* Diagonal similarity M := S^-1 M S by powers of 2 that equalise row and column norms
 * (the scaling step of LAPACK xGEBAL; Parlett & Reinsch 1969). */
static void balance(double *M, double *S, int n) {
    for (int i = 0; i < n; ++i) S[i] = 1.0;
    int done = 0;
    while (!done) {
        done = 1;
        for (int i = 0; i < n; ++i) {
            double c = 0.0, r = 0.0;
            for (int j = 0; j < n; ++j)
                if (j != i) { c += fabs(M[j * n + i]); r += fabs(M[i * n + j]); }
            if (c == 0.0 || r == 0.0) continue;
            double g = r / 2.0, f = 1.0, s = c + r;
            while (c < g) { f *= 2.0; c *= 4.0; }
            g = r * 2.0;
            while (c > g) { f /= 2.0; c /= 4.0; }
            if ((c + r) / f < 0.95 * s) {
                done = 0;
                S[i] *= f;
                for (int j = 0; j < n; ++j) { M[i * n + j] /= f; M[j * n + i] *= f; }
            }
        }
    }
}

/* Phi = e^{A h}, Gam = int_0^h e^{A s} ds B from expm([[A, B], [0, 0]] h): balancing, then
 * scaling and squaring with the [6/6] Pade approximant (Golub & Van Loan, Alg. 9.3.1). */
static int zoh(double h, double *Phi, double *Gam) {
    const int n = NZ;
    double *M = calloc((size_t)(n * n), sizeof(double));
    double *X = calloc((size_t)(n * n), sizeof(double));
    double *T = calloc((size_t)(n * n), sizeof(double));
    double *N = calloc((size_t)(n * n), sizeof(double));
    double *D = calloc((size_t)(n * n), sizeof(double));
    double *S = calloc((size_t)n, sizeof(double));
    int status = -1;
    if (!M || !X || !T || !N || !D || !S) goto done;
    for (int i = 0; i < NX; ++i) {
        for (int j = 0; j < NX; ++j) M[i * n + j] = A[i * NX + j] * h;
        for (int j = 0; j < NU; ++j) M[i * n + NX + j] = B[i * NU + j] * h;
    }
    balance(M, S, n);
    double norm = 0.0;
    for (int j = 0; j < n; ++j) {
        double s = 0.0;
        for (int i = 0; i < n; ++i) s += fabs(M[i * n + j]);
        if (s > norm) norm = s;
    }
    int squarings = 0;
    if (norm > 0.5) squarings = (int)ceil(log2(norm / 0.5));
    double scale = ldexp(1.0, -squarings);
    for (int i = 0; i < n * n; ++i) M[i] *= scale;
    const int q = 6;
    double c = 1.0;
    for (int i = 0; i < n * n; ++i) { X[i] = M[i]; N[i] = 0.0; D[i] = 0.0; }
    for (int i = 0; i < n; ++i) { N[i * n + i] = 1.0; D[i * n + i] = 1.0; }
    for (int k = 1; k <= q; ++k) {
        c = c * (double)(q - k + 1) / (double)(k * (2 * q - k + 1));
        if (k > 1) { matmul(M, X, T, n); memcpy(X, T, sizeof(double) * (size_t)(n * n)); }
        double sign = (k % 2) ? -1.0 : 1.0;
        for (int i = 0; i < n * n; ++i) { N[i] += c * X[i]; D[i] += sign * c * X[i]; }
    }
    if (solve(D, N, n) != 0) goto done;  /* N := D^-1 N */
    for (int s = 0; s < squarings; ++s) {
        matmul(N, N, T, n);
        memcpy(N, T, sizeof(double) * (size_t)(n * n));
    }
    for (int i = 0; i < NX; ++i) {  /* undo the balancing: E = S E_b S^-1 */
        for (int j = 0; j < NX; ++j) Phi[i * NX + j] = S[i] * N[i * n + j] / S[j];
        for (int j = 0; j < NU; ++j) Gam[i * NU + j] = S[i] * N[i * n + NX + j] / S[NX + j];
    }
    status = 0;
done:
    free(M); free(X); free(T); free(N); free(D); free(S);
    return status;
}

static double output(const Model *m, int i) {
    double y = 0.0;
    for (int j = 0; j < NX; ++j) y += C[i * NX + j] * m->s.x[j];
    for (int k = 0; k < NU; ++k) y += D[i * NU + k] * m->s.u[k];
    return y;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String cats[]) {
    (void)n; (void)cats;
    if (!c) return fmi2Error;
    ((Model *)c)->logging = on;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources; (void)visible;
    Model *m = calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->cb = cb;
    m->logging = logging;
    snprintf(m->name, sizeof m->name, "%s", name ? name : "fmu");
    if (type != fmi2CoSimulation) {
        logmsg(m, fmi2Error, "This FMU supports co-simulation only.");
        free(m);
        return NULL;
    }
    if (!guid || strcmp(guid, GUID) != 0) {
        logmsg(m, fmi2Error, "The GUID does not match the modelDescription.xml of this FMU.");
        free(m);
        return NULL;
    }
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    if (!c) return fmi2Error;
    ((Model *)c)->s.time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    memset(&((Model *)c)->s, 0, sizeof(State));
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real v[]) {
    Model *m = (Model *)c;
    if (!m) return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) {
        if (vr[i] < NU) v[i] = m->s.u[vr[i]];
        else if (vr[i] < NU + NY) v[i] = output(m, (int)(vr[i] - NU));
        else { logmsg(m, fmi2Error, "Unknown value reference."); return fmi2Error; }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real v[]) {
    Model *m = (Model *)c;
    if (!m) return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) {
        if (vr[i] >= NU) { logmsg(m, fmi2Error, "Only inputs can be set."); return fmi2Error; }
        if (!isfinite(v[i])) { logmsg(m, fmi2Error, "Input is not finite."); return fmi2Error; }
        m->s.u[vr[i]] = v[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[],
    size_t n, fmi2Integer v[]) {
    (void)vr; (void)v; return (c && n == 0) ? fmi2OK : fmi2Error;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[],
    size_t n, fmi2Boolean v[]) {
    (void)vr; (void)v; return (c && n == 0) ? fmi2OK : fmi2Error;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[],
    size_t n, fmi2String v[]) {
    (void)vr; (void)v; return (c && n == 0) ? fmi2OK : fmi2Error;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[],
    size_t n, const fmi2Integer v[]) {
    (void)vr; (void)v; return (c && n == 0) ? fmi2OK : fmi2Error;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[],
    size_t n, const fmi2Boolean v[]) {
    (void)vr; (void)v; return (c && n == 0) ? fmi2OK : fmi2Error;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[],
    size_t n, const fmi2String v[]) {
    (void)vr; (void)v; return (c && n == 0) ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    if (!c || !state) return fmi2Error;
    if (!*state) *state = malloc(sizeof(State));
    if (!*state) return fmi2Error;
    memcpy(*state, &((Model *)c)->s, sizeof(State));
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    if (!c || !state) return fmi2Error;
    memcpy(&((Model *)c)->s, state, sizeof(State));
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    if (state) { free(*state); *state = NULL; }
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c; (void)state; *size = sizeof(State); return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte out[],
                                 size_t size) {
    (void)c;
    if (!state || size < sizeof(State)) return fmi2Error;
    memcpy(out, state, sizeof(State));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte in[], size_t size,
                                   fmi2FMUstate *state) {
    (void)c;
    if (size < sizeof(State)) return fmi2Error;
    if (!*state) *state = malloc(sizeof(State));
    if (!*state) return fmi2Error;
    memcpy(*state, in, sizeof(State));
    return fmi2OK;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real du[], fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz;
    return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)v;
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)v;
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noPrior) {
    Model *m = (Model *)c;
    (void)noPrior;
    if (!m) return fmi2Error;
    if (!(h > 0.0) || !isfinite(h)) {
        logmsg(m, fmi2Error, "The communication step size must be positive and finite.");
        return fmi2Error;
    }
    const double *phi, *gam;
    if (SAMPLE_TIME > 0.0 && fabs(h - SAMPLE_TIME) <= 1e-12 * SAMPLE_TIME) {
        phi = AD; gam = BD;
    } else {
        if (h != m->s.h) {
            if (zoh(h, m->s.Phi, m->s.Gam) != 0) {
                logmsg(m, fmi2Error, "The matrix exponential for this step size failed.");
                return fmi2Error;
            }
            m->s.h = h;
        }
        phi = m->s.Phi; gam = m->s.Gam;
    }
    double xn[NX + 1];
    for (int i = 0; i < NX; ++i) {
        double s = 0.0;
        for (int j = 0; j < NX; ++j) s += phi[i * NX + j] * m->s.x[j];
        for (int k = 0; k < NU; ++k) s += gam[i * NU + k] * m->s.u[k];
        xn[i] = s;
    }
    memcpy(m->s.x, xn, sizeof(double) * NX);
    m->s.time = t + h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)s; if (!c) return fmi2Error; *v = fmi2OK; return fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (!c || s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Model *)c)->s.time;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)c; (void)s; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    (void)c; (void)s; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)c; (void)s; (void)v; return fmi2Discard;
}
"""


def _header_dir() -> Path:
    """Directory of the FMI 2.0 standard headers (shipped with fmpy)."""
    try:
        import fmpy  # noqa: PLC0415 - only needed at export time
    except ImportError as err:
        msg = "export_fmu needs the FMI 2.0 headers shipped with fmpy; install fmpy."
        raise ModelError(msg) from err
    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        msg = f"FMI 2.0 headers not found in {str(path)!r}."
        raise ModelError(msg)
    return path


def _model_description(
    plant: Plant, ident: str, guid: str, sample_time: float | None, description: str
) -> str:
    m, p = plant.n_inputs, plant.n_outputs
    units = sorted({u for u in (*plant.input_units, *plant.output_units) if u})
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        (f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(ident)} '
         f'guid="{guid}" description={quoteattr(description)} generationTool="flexarm_ros" '
         f'generationDateAndTime="{datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")}" '
         'variableNamingConvention="flat" numberOfEventIndicators="0">'),
        (f'  <CoSimulation modelIdentifier="{ident}" '
         'canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true" '
         'canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true">'),
        f'    <SourceFiles><File name="{ident}.c"/></SourceFiles>',
        "  </CoSimulation>",
    ]
    if units:
        lines.append("  <UnitDefinitions>")
        lines.extend(f"    <Unit name={quoteattr(u)}/>" for u in units)
        lines.append("  </UnitDefinitions>")
    step = f' stepSize="{sample_time!r}"' if sample_time else ""
    lines.append(f'  <DefaultExperiment startTime="0.0" stopTime="1.0"{step}/>')
    lines.append("  <ModelVariables>")
    for i, name in enumerate(plant.input_names):
        unit = f" unit={quoteattr(plant.input_units[i])}" if plant.input_units[i] else ""
        lines.append(
            f'    <ScalarVariable name={quoteattr(name)} valueReference="{i}" '
            'causality="input" variability="continuous" '
            f'description="plant input {i} (held over each step)">'
            f'<Real start="0.0"{unit}/></ScalarVariable>'
        )
    for i, name in enumerate(plant.output_names):
        unit = f" unit={quoteattr(plant.output_units[i])}" if plant.output_units[i] else ""
        lines.append(
            f'    <ScalarVariable name={quoteattr(name)} valueReference="{m + i}" '
            'causality="output" variability="continuous" initial="calculated" '
            f'description="plant output {i}: C x + D u"><Real{unit}/></ScalarVariable>'
        )
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    deps = []
    for i in range(p):
        inputs = [str(j + 1) for j in range(m) if plant.D[i, j] != 0.0]
        deps.append(f'      <Unknown index="{m + i + 1}" dependencies="{" ".join(inputs)}"/>')
    lines.extend(["    <Outputs>", *deps, "    </Outputs>"])
    lines.extend(["    <InitialUnknowns>", *deps, "    </InitialUnknowns>"])
    lines.extend(["  </ModelStructure>", "</fmiModelDescription>", ""])
    return "\n".join(lines)


def export_fmu(
    plant: Plant,
    path: str | Path,
    *,
    sample_time: float | None = None,
    description: str = "",
    compiler: str = "gcc",
) -> Path:
    """Export a linear plant as an FMI 2.0 co-simulation FMU with compiled C code.

    Parameters
    ----------
    plant : Plant
        Continuous-time model (n states, m inputs, p outputs), e.g. the ROM of sec. 2.3.3 with
        input ``torque`` [N m].
    path : path
        Output file (``.fmu`` appended if missing); the model identifier is its stem (made a C
        identifier). An existing directory is refused (name the file inside it instead).
    sample_time : float, optional
        Communication step [s] for which the exact ZOH matrices are precomputed here (e.g. 2e-4
        for the 5 kHz loop); also the default experiment's step size. Other step sizes are
        integrated with the C matrix exponential.
    description : str
        Model description text.
    compiler : str
        C compiler command (``gcc``; any compiler accepting gcc's options).

    Returns
    -------
    Path
        The written ``.fmu``.

    Raises
    ------
    ModelError
        If ``path`` is an existing directory, ``sample_time`` is not positive and finite, a
        signal name is not unique, the compiler is missing or the generated code does not
        compile.
    """
    if not isinstance(plant, Plant):
        msg = f"plant must be a flexarm_ros Plant, got {type(plant).__name__!r}."
        raise ModelError(msg)
    if sample_time is not None and not (np.isfinite(sample_time) and sample_time > 0.0):
        msg = f"sample_time must be a positive finite number of seconds, got {sample_time!r}."
        raise ModelError(msg)
    names = (*plant.input_names, *plant.output_names)
    if len(set(names)) != len(names):
        msg = f"FMU variable names must be unique; inputs and outputs are {names!r}."
        raise ModelError(msg)
    if Path(path).is_dir():
        msg = (
            f"The FMU path {str(path)!r} is an existing directory; give the file to write, "
            f"e.g. {str(Path(path) / 'flexarm_rom.fmu')!r}."
        )
        raise ModelError(msg)
    cc = shutil.which(compiler)
    if cc is None:
        msg = f"C compiler {compiler!r} not found on PATH; export_fmu needs it."
        raise ModelError(msg)
    path = Path(path)
    if path.suffix != ".fmu":
        path = path.with_name(path.name + ".fmu")
    ident = _identifier(path)
    n, m, p = plant.n_states, plant.n_inputs, plant.n_outputs
    if sample_time is not None:
        ad, bd = zoh_discretise(plant, float(sample_time))
    else:
        ad, bd = np.zeros((n, n)), np.zeros((n, m))
    digest = hashlib.sha256()
    for arr in (plant.A, plant.B, plant.C, plant.D, ad, bd):
        digest.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    digest.update(repr((names, sample_time)).encode())
    guid = "{" + str(uuid.UUID(bytes=digest.digest()[:16], version=4)) + "}"
    arrays = "".join(
        _c_array(name, arr)
        for name, arr in (("A", plant.A), ("B", plant.B), ("C", plant.C), ("D", plant.D),
                          ("AD", ad), ("BD", bd))
    )
    source = (
        _C_TEMPLATE.replace("@NX@", str(n)).replace("@NU@", str(m)).replace("@NY@", str(p))
        .replace("@GUID@", guid)
        .replace("@SAMPLE_TIME@", repr(float(sample_time)) if sample_time else "0.0")
        .replace("@ARRAYS@", arrays)
    )
    xml = _model_description(
        plant, ident, guid, sample_time,
        description or f"Linear plant, {n} states, inputs {plant.input_names!r}, "
        f"outputs {plant.output_names!r} (flexarm_ros ROM)",
    )
    with tempfile.TemporaryDirectory() as tmp:
        tmpdir = Path(tmp)
        c_file = tmpdir / f"{ident}.c"
        so_file = tmpdir / f"{ident}.so"
        c_file.write_text(source, encoding="utf-8")
        cmd = [cc, "-shared", "-fPIC", "-O2", "-std=c99", "-fvisibility=hidden",
               f"-I{_header_dir()}", "-o", str(so_file), str(c_file), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)  # noqa: S603
        if proc.returncode != 0:
            msg = f"The generated FMU C code did not compile with {compiler!r}: {proc.stderr}"
            raise ModelError(msg)
        path.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", xml)
            zf.write(so_file, f"binaries/{FMU_PLATFORM}/{ident}.so")
            zf.write(c_file, f"sources/{ident}.c")
    return path



