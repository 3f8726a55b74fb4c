"""Every diagnostic code the language reports, with its long explanation: what `rewardlang explain
CODE` prints and what `docs/errors.md` is generated from (`python -m rewardlang.codes`).

A code's first digit is its stage: E0 reading and parsing, E1 declarations, E2 names, E3 shapes and
built-in calls, E4 parameters and family axes, E5 numerics (the interval proofs), E6 families, E7
compiled specs, E8 environments and their sources; W codes are warnings of the same stages. Each
entry's `example`, where one fits in a few lines, is a spec that reports the code; the tests load
every example and hold each to its code, and hold this registry to the codes the checker raises.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass


@dataclass(frozen=True)
class Code:
    code: str
    title: str
    explanation: str
    example: str | None = None  # a spec that reports the code


def _code(code: str, title: str, explanation: str, example: str | None = None) -> Code:
    return Code(code, title, textwrap.dedent(explanation).strip(),
                None if example is None else textwrap.dedent(example).strip() + "\n")


_ALL = [
    _code("E001", "unreadable character", """
        The file holds a character the language has no use for (outside a string or a comment),
        or bytes that are not UTF-8. Specs are UTF-8 text; names are ASCII letters, digits and
        underscores, and operators are `+ - * / ^ **`, comparisons and parentheses.
        """, """
        term t = 2 $ 3
        """),
    _code("E002", "unexpected token", """
        The parser met a token where the grammar allows none of that kind: the message names what
        it found and the hint what it expected there. Common causes: a missing operator between
        two values, a declaration keyword inside an expression, a positional argument after a
        keyword argument (`f(x=1, 2)`). Parsing resumes at the next declaration, so one file shows
        each broken declaration once.
        """, """
        term t = 1 2
        """),
    _code("E003", "unexpected end of input", """
        The file ends in the middle of a declaration: an unclosed bracket, or an operator with
        nothing after it. The caret points at the last character; the hint says what could come
        next.
        """, """
        term t = (1 +
        """),
    _code("E004", "nested too deeply", """
        Brackets, calls, unary signs and powers nested more than 1000 levels deep (or a chain of
        more than 20,000 operators) are refused rather than risking the interpreter's stack. No
        reward needs that depth: split the expression into several terms.
        """),
    _code("E005", "number too large", """
        A number literal is beyond what a float can hold (about 1.8e308). Write `inf` for infinity;
        anything that large overflows float32 (E504) in any case.
        """, """
        term t = 1e999
        """),
    _code("E101", "env declaration", """
        A spec has at most one `env` declaration, of a known kind with its arguments as strings:
        `env dmc("domain", "task")` or `env gym("EnvId-v5")`. Rolling out a reward (`validate`,
        `train`) needs one; checking and compiling do not.
        """, """
        env dmc("cheetah", "run")
        env gym("Pendulum-v1")
        signal u = action
        reward r = -sum(u ^ 2)
        """),
    _code("E102", "no reward, or no nominal", """
        A spec needs at least one `reward`; with several, `nominal NAME` says which one the agent
        acts under and is judged by.
        """, """
        signal u = action
        reward a = -sum(u ^ 2)
        reward b = -mean(u ^ 2)
        """),
    _code("E103", "several nominals", """
        A spec has one `nominal` declaration. To train on several rewards, declare a family
        (`family tasks = set(a, b)`) and pass it with `--family` or `--tasks`.
        """, """
        signal u = action
        reward a = -sum(u ^ 2)
        reward b = -mean(u ^ 2)
        nominal a
        nominal b
        """),
    _code("E104", "not a reward instance", """
        Where a reward is expected (`nominal`, a family's member, `--reward` on the command line),
        the text must name a reward, with its parameters bound if it has any: `stand`,
        `stand_at(h=0.5)`. A term, a signal or an expression is not a reward.
        """, """
        signal u = action
        term effort = sum(u ^ 2)
        reward r = -effort
        nominal effort
        """),
    _code("E105", "unknown parameter type", """
        Reward parameters are real numbers: `reward stand_at(h: real in [0.3, 0.7]) = ...`.
        """, """
        signal x = obs[0]
        reward at(p: int in [0, 1]) = -(x - p) ^ 2
        """),
    _code("E106", "malformed range", """
        A range is `in [lo, hi]`, two numbers in square brackets.
        """, """
        param k = 1.0 in [0.5]
        signal u = action
        reward r = -k * sum(u ^ 2)
        """),
    _code("E107", "not a constant number", """
        Parameter ranges, defaults, a param's value and grid ends must be numbers known without
        running the env: literals, `inf`, or arithmetic on them. Signals and terms are values per
        step and cannot set them; grid ends must also be finite.
        """, """
        signal x = obs[0]
        param k = x in [0, 1]
        reward r = -k * x ^ 2
        """),
    _code("E108", "not a finite float32", """
        A declared number (a param's value, a range's end, a default) is beyond float32's range,
        where rewards are computed. Scale the quantity, or use `inf` for an open end of a range.
        """, """
        param k = 1e39 in [0, inf]
        signal u = action
        reward r = -k * sum(u ^ 2)
        """),
    _code("E201", "unknown name", """
        A name that no declaration defines, nor a built-in constant or function; the hint suggests
        the closest known name. Declarations may come in any order, so the name can be defined
        below its use.
        """, """
        signal u = action
        reward r = -sum(v ^ 2)
        """),
    _code("E202", "declared twice", """
        Each name is declared once per spec: signals, terms, params, rewards and families share
        one namespace, and a reward's parameters must not shadow a global name.
        """, """
        signal u = action
        term u = 1
        reward r = -sum(u ^ 2)
        """),
    _code("E203", "cycle between definitions", """
        A term (or signal) is defined in terms of itself, directly or through others. Each step's
        values are computed in order, so definitions must form a chain without loops.
        """, """
        term a = b + 1
        term b = a * 2
        reward r = a
        """),
    _code("E204", "unknown function", """
        Only the built-in functions can be called (`tolerance`, `sum`, `prod`, `mean`, `norm`,
        `clip`, `abs`, `exp`, `log`, `sqrt`, `where`, `atan2`, ...; `docs/language.md` lists them
        all); the hint suggests the closest one. Terms and rewards are values, not functions.
        """, """
        signal x = obs[0]
        reward r = -squared(x)
        """),
    _code("E205", "a name used as the wrong kind", """
        A reward used inside another expression, or a built-in function used as a value. Rewards
        are the top of a spec: share their common part as a term and use the term in both. Call a
        function with parentheses.
        """, """
        signal u = action
        reward a = -sum(u ^ 2)
        reward b = 2 * a
        nominal a
        """),
    _code("E206", "an env source outside a signal", """
        Env sources (`physics.*`, `data.*`, `info.*`, `obs`, `action`, ...) are read only in
        `signal` declarations, where the binding checks them against the env; terms and rewards
        use the signals. Declare `signal s = <source>` and use `s`.
        """, """
        term t = sum(action ^ 2)
        reward r = -t
        """),
    _code("E207", "a built-in name declared", """
        A declaration takes the name of a built-in function or constant (`sum`, `max`, `inf`,
        `pi`, ...). Rename it.
        """, """
        signal u = action
        term sum = 1
        reward r = -mean(u ^ 2)
        """),
    _code("E301", "shapes do not combine", """
        Elementwise operations need equal shapes, or a scalar on one side: a 3-vector plus a
        2-vector is an error. Vector literals hold scalars. Shapes of signals come from the env
        (an action of 6 entries is a 6-vector); index or reduce (`sum`, `mean`, `norm`) to match.
        """, """
        term t = [1, 2, 3] + [1, 2]
        reward r = sum(t)
        """),
    _code("E302", "a reward that is not a scalar", """
        A reward is one number per step. Reduce a vector with `sum(...)`, `mean(...)` or
        `norm(...)`.
        """, """
        term t = [1, 2]
        reward r = t
        """),
    _code("E303", "wrong number of arguments", """
        A built-in called with too few or too many arguments; the hint gives its signature.
        """, """
        signal x = obs[0]
        reward r = -abs(x, 2)
        """),
    _code("E304", "bad keyword argument", """
        A built-in given a keyword it does not take, a keyword twice, or keywords where it takes
        none; the hint lists the ones it takes (e.g. `tolerance(x, bounds=, margin=, sigmoid=,
        value_at_margin=)`).
        """, """
        signal x = obs[0]
        reward r = tolerance(x, bound=(0, 1))
        """),
    _code("E305", "tolerance bounds not a pair", """
        `tolerance`'s `bounds` is a pair `(lo, hi)` in round brackets, as in dm_control.
        """, """
        signal x = obs[0]
        reward r = tolerance(x, bounds=1)
        """),
    _code("E306", "bounds inverted or not finite where they must be", """
        `tolerance(x, bounds=(lo, hi))` and `clip(x, lo, hi)` need lo <= hi; dm_control raises on
        inverted bounds too. The message shows the values, also when they come from a family's
        parameter (the member that inverts them).
        """, """
        signal x = obs[0]
        reward r = tolerance(x, bounds=(2, 1))
        """),
    _code("E307", "bad tolerance margin or sigmoid", """
        `margin` is a finite number >= 0 and `sigmoid` one of dm_control's: "gaussian",
        "hyperbolic", "long_tail", "reciprocal", "cosine", "linear", "quadratic", "tanh_squared".
        "linear" and "quadratic" also need `value_at_margin` < 1 (or 0 for "quadratic" at 1).
        """, """
        signal x = obs[0]
        reward r = tolerance(x, bounds=(0, 1), margin=1, sigmoid="logistic")
        """),
    _code("E308", "tolerance settings that change per step", """
        `tolerance`'s bounds, margin, sigmoid and value_at_margin are settings, fixed for a
        reward (numbers, constants, params and reward parameters); only its first argument may
        read signals and terms.
        """, """
        signal x = obs[0]
        signal y = obs[1]
        reward r = tolerance(x, bounds=(y, 1))
        """),
    _code("E309", "a value of the wrong kind", """
        A string or a tuple where a number is needed: strings are only `tolerance`'s sigmoid and
        physics-method arguments, and tuples only `tolerance`'s bounds (write `[a, b]` for a
        vector).
        """, """
        term t = "fast" + 1
        reward r = t
        """),
    _code("E310", "bad index", """
        Indices are integer constants (or slices of them, with a non-zero step) into a vector or
        a matrix; a scalar cannot be indexed. An index past the end is E803 for an env source.
        """, """
        term t = 1
        reward r = t[0]
        """),
    _code("E401", "empty range", """
        A range `[lo, hi]` or a grid axis `a .. b` with lo > hi.
        """, """
        signal x = obs[0]
        reward at(p: real in [1, 0]) = -(x - p) ^ 2
        """),
    _code("E402", "a value outside its range", """
        A parameter's value (a param's nominal, a grid point, a bound argument, the support of a
        sampling distribution) lies outside the range its declaration gives. Widen the range or
        move the value.
        """, """
        signal x = obs[0]
        reward at(p: real in [0, 1]) = -(x - p) ^ 2
        nominal at(p=2)
        """),
    _code("E403", "grid axis without a positive step", """
        A grid axis is `name = a .. b step s` with s > 0 (or a list of values).
        """, """
        signal x = obs[0]
        reward at(p: real in [0, 1]) = -(x - p) ^ 2
        nominal at(p=0.5)
        family g = grid(at, p = 0 .. 1 step 0)
        """),
    _code("E404", "no such parameter", """
        A reward instance or a family axis names a parameter the reward does not declare (nor is
        it a global `param`); the hint lists the reward's parameters.
        """, """
        signal x = obs[0]
        reward at(p: real in [0, 1]) = -(x - p) ^ 2
        nominal at(q=0.5)
        """),
    _code("E405", "a parameter without a value", """
        A reward with parameters is used (as the nominal, in a set, by a family) without a value
        for one of them, and it has no default. Bind it (`at(p=0.5)`), give it a default
        (`p: real in [0, 1] = 0.5`), or add a family axis for it.
        """, """
        signal x = obs[0]
        reward at(p: real in [0, 1]) = -(x - p) ^ 2
        nominal at
        """),
    _code("E406", "bound twice", """
        A parameter bound twice in one instance, or a grid or sample axis given twice.
        """, """
        signal x = obs[0]
        reward at(p: real in [0, 1]) = -(x - p) ^ 2
        nominal at(p=0.5, p=0.6)
        """),
    _code("E407", "grid too large", """
        A grid family has more members than the limit (the product of its axes' lengths). Use a
        coarser step, fewer axes, or a continuous family (`sample(...)`) that draws members per
        transition instead of enumerating them.
        """, """
        signal x = obs[0]
        reward at(p: real in [0, 1]) = -(x - p) ^ 2
        nominal at(p=0.5)
        family g = grid(at, p = 0 .. 1 step 1e-9)
        """),
    _code("E501", "sqrt of a value that can be negative", """
        The interval proof found that the argument of `sqrt` can be negative for some signal
        value the env can produce (the message gives the interval, and the input that reaches
        it). Take `abs(...)` or `clip(...)` first, or declare the signal's range if the env's
        physics bounds it (`signal h = physics.height() in [0, 2]`).
        """, """
        signal x = obs[0]
        reward r = sqrt(x)
        """),
    _code("E502", "log of a value that can be <= 0", """
        The argument of `log` can be zero or negative. Add a positive floor (`log(x + 1e-6)` of a
        non-negative x, `log(max(x, 1e-6))`) or declare the signal's range.
        """, """
        signal x = obs[0]
        reward r = log(x)
        """),
    _code("E503", "non-integer power of a value that can be negative", """
        `x ^ 0.5` (or any non-integer exponent) of an x that can be negative is NaN. Take
        `abs(x)` first, clip it, or declare its range. Integer exponents are fine for any sign.
        """, """
        signal x = obs[0]
        reward r = x ^ 0.5
        """),
    _code("E504", "float32 overflow, underflow or 0 * inf", """
        Rewards are computed in float32. A constant above about 3.4e38 overflows to inf, one below
        about 1.4e-45 becomes 0, and a product whose factors can be 0 and inf is NaN. The message
        says which; rescale the quantity.
        """, """
        term t = 1e39
        reward r = t
        """),
    _code("E505", "division by zero", """
        A divisor that is always 0 (a constant, or 0 in float32), or a negative power of a base
        that is 0. A divisor that can be zero for some inputs is the warning W501.
        """, """
        signal x = obs[0]
        reward r = x / 0
        """),
    _code("E506", "asin or acos outside [-1, 1]", """
        `asin` and `acos` are defined on [-1, 1]; the proof found an argument that can leave it.
        Clip it (`asin(clip(x, -1, 1))`) or declare the signal's range. A cosine or a rotation
        entry the binding knows as such already lies in [-1, 1].
        """, """
        signal x = obs[0]
        reward r = acos(x)
        """),
    _code("E601", "unknown family kind", """
        A family is `perturb(...)` (scaled weights or exponents of a sum or a product), `grid(...)`
        (a reward's parameters on a grid), `sample(...)` (a reward's parameters drawn from
        distributions) or `set(...)` (a list of rewards).
        """, """
        signal u = action
        reward r = -sum(u ^ 2)
        family f = mix(r)
        """),
    _code("E602", "perturb of a reward that is no sum or product", """
        `perturb(R, ...)` scales the weights of `R = sum(w * t, ...)` or the exponents of
        `R = prod(t ^ e, ...)`; R must be one of these at its top level.
        """, """
        signal u = action
        reward r = -mean(u ^ 2)
        family f = perturb(r, loguniform(0.5, 2.0))
        """),
    _code("E603", "perturbed exponent of a value that can be negative", """
        A multiplicative family raises each factor to a perturbed, non-integer exponent, which is
        NaN for a negative factor. Keep the factors >= 0 (tolerance terms are in [0, 1]), or
        declare their ranges.
        """, """
        signal x = obs[0]
        term t = x
        reward r = prod(t ^ 1.0, t ^ 2.0)
        family f = perturb(r, loguniform(0.5, 2.0))
        """),
    _code("E604", "bad distribution", """
        `perturb` draws its factors from `loguniform(lo, hi)`, which needs 0 < lo < hi < inf, or
        `lognormal(sigma)`, which needs sigma > 0; `sample` axes draw from `uniform(lo, hi)`,
        `loguniform(lo, hi)`, `normal(mu, sigma)` or `lognormal(mu, sigma)`.
        """, """
        signal u = action
        reward r = sum(-1.0 * sum(u ^ 2))
        family f = perturb(r, loguniform(0, 2.0))
        """),
    _code("E605", "the nominal outside its family", """
        A family must contain the nominal reward: perturbations with Delta = 1 in their support,
        a grid whose axes include the nominal's values. Relabelling conditions on the nominal as
        one of the family's members.
        """, """
        signal u = action
        reward r = sum(-1.0 * sum(u ^ 2))
        family f = perturb(r, loguniform(2.0, 4.0))
        """),
    _code("E606", "malformed family", """
        A family's arguments: `perturb(R, DIST[, stratified][, size=N])`, `grid(R, p = a .. b
        step s, ...)`, `sample(R, p ~ DIST, ...)`, `set(R1, R2, ...)`; the reward comes first.
        """, """
        signal u = action
        reward r = sum(-1.0 * sum(u ^ 2))
        family f = perturb(loguniform(0.5, 2.0), r)
        """),
    _code("E701", "a reward the compiled spec cannot express", """
        A compiled spec has a fixed layout of psi (the reward's parameters): a reward that is in
        no family and is not the nominal, or a parameter value that its family does not vary,
        cannot be given to it. Add the reward (or the parameter's axis) to a family and compile
        again.
        """),
    _code("E702", "unknown signal shape when compiling", """
        Compiling needs every signal's shape, which comes from the env: its library could not be
        imported or the env not made on this machine. Install it (`gymnasium[mujoco]`,
        `dm-control`), or fix the env error reported with it.
        """),
    _code("E703", "artifact does not match its hash", """
        A compiled artifact directory (`rewardlang compile -o`) was edited or damaged after it was
        written: its files no longer hash to what it records. Compile the spec again.
        """),
    _code("E801", "unknown env", """
        The env declaration names no known dm_control domain or task, or no registered gymnasium
        id; the hint suggests the closest ones.
        """, """
        env dmc("cheetah", "sprint")
        signal u = action
        reward r = -sum(u ^ 2)
        """),
    _code("E802", "unknown source", """
        A signal reads a source the env does not have: a physics method, a model name (body,
        site, joint, sensor), a data field or an info key. The hint lists what exists, closest
        first. `docs/language.md` lists the sources of each env kind.
        """, """
        env dmc("cheetah", "run")
        signal v = physics.velocity_x()
        reward r = v
        """),
    _code("E803", "index past the source's shape", """
        An index into an env source is out of range for the shape the env gives (the message
        gives the shape), or selects by something other than a literal integer or name.
        """, """
        env gym("Pendulum-v1")
        signal x = obs[5]
        reward r = x
        """),
    _code("E804", "bad physics-method call", """
        A physics method called with the wrong arguments, or with arguments that are not literal
        numbers or strings (`physics.site_distance("ball", "target")`).
        """, """
        env dmc("cheetah", "run")
        signal v = physics.speed(2)
        reward r = v
        """),
    _code("E805", "a source that gives no numbers", """
        The source exists but gives no single numeric value (a dict, a text, a composite space),
        or combines sources of shapes that do not broadcast. Select a numeric entry.
        """),
    _code("E806", "spec written for another env", """
        `RewardSpecWrapper` was put around an env other than the one the spec declares. Wrap the
        env the spec names, or change its `env` line.
        """),
    _code("E807", "vector reward of a non-linear reward", """
        `vector_reward=True` (the MO-Gymnasium view) needs the nominal to be `sum(w * term, ...)`:
        each term becomes one objective and the weights the linear scalarisation.
        """),
    _code("E808", "env unavailable here", """
        The env is known but could not be made on this machine: a missing dependency, or a task
        that renders without an OpenGL backend (set `MUJOCO_GL=egl` or `osmesa`). The message
        gives the env's own error.
        """),
    _code("E809", "declared range no value of the env satisfies", """
        A signal's declared range (`signal u = action in [2, 3]`) contradicts what the env can
        produce (an action bounded in [-1, 1]). Declared ranges narrow what the env guarantees;
        they cannot contradict it.
        """, """
        env gym("Pendulum-v1")
        signal u = action in [3, 4]
        reward r = -sum(u ^ 2)
        """),
    _code("W201", "never used", """
        A signal, term, param or reward parameter that nothing reads. It costs a value per step
        (a signal is stored in the replay); remove it, or use it.
        """, """
        signal x = obs[0]
        signal y = obs[1]
        reward r = -x ^ 2
        """),
    _code("W501", "division by a value that can be zero", """
        A divisor whose interval contains 0 for inputs the env can produce; a step where it is 0
        gives inf or NaN. Guard it (`x / max(d, 1e-6)` of a non-negative d), or declare the
        signal's range if the env bounds it away from 0.
        """, """
        signal x = obs[0]
        reward r = 1 / x
        """),
    _code("W701", "family members that are the same reward", """
        Two members of a family compute the same reward (a repeated grid value, a parameter the
        reward does not read): they get separate rows, statistics and conditioning but teach the
        agent nothing new. Drop one, or vary a parameter the reward reads.
        """, """
        signal x = obs[0]
        reward at(p: real in [0, 1]) = -(x - p) ^ 2
        nominal at(p=0.5)
        family s = set(at(p=0.5), at(p=0.5))
        """),
]

CODES: dict[str, Code] = {c.code: c for c in _ALL}


def explain(code: str) -> str:
    """The long explanation of `code` as `rewardlang explain` prints it; KeyError if unknown."""
    c = CODES[code.upper()]
    text = f"{c.code}: {c.title}\n\n{c.explanation}\n"
    if c.example:
        text += "\nFor example:\n\n" + textwrap.indent(c.example, "    ")
    return text


def markdown() -> str:
    """docs/errors.md."""
    out = ["# Diagnostic codes", "",
           "Every code `rewardlang check`, `compile` and `validate` report, with what causes it and how to fix",
           "it. `rewardlang explain CODE` prints one of them. This file is generated from",
           "`rewardlang/codes.py` (`python -m rewardlang.codes > docs/errors.md`); a test holds the two equal.",
           "", "| code | meaning |", "| --- | --- |"]
    out += [f"| [{c.code}](#{c.code.lower()}) | {c.title} |" for c in _ALL]
    for c in _ALL:
        out += ["", f"## {c.code}", "", f"**{c.title}.** " + " ".join(c.explanation.split("\n"))]
        if c.example:
            out += ["", "```", c.example.rstrip("\n"), "```"]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(markdown(), end="")
