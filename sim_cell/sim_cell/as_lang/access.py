"""Variable, location and fallback-expression access for the compiler.

:class:`Access` turns variables into ``ref(frame) -> (dict, key)``, getters and setters
(used by statements such as TCP_RECV that store into variables), and location
expressions into closures returning :class:`~.values.Trans` / :class:`~.values.JointVals`.
Real and string expressions are normally generated as Python source (:mod:`.pygen`); the
closure compiler here handles what that calls back for ($DECODE, DX/DY/DZ, DISTANCE,
INRANGE).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sim_cell.as_lang import ast as A
from sim_cell.as_lang import values as V
from sim_cell.as_lang.builtins import FALSE, FUNCTIONS, TRUE, FmtSpec, as_int, check_string, f32
from sim_cell.as_lang.builtins import decode as _decode
from sim_cell.as_lang.errors import ASError, ASRuntimeError


def element_after(key: tuple, k: int) -> tuple:
    """Return the key of the array element ``k`` places after ``key`` along its first index
    (``a[i, j]`` -> ``a[i + k, j]``): the consecutive elements that DECOMPOSE, TCP_RECV,
    TCP_SEND and the address arrays of TCP_ACCEPT / TCP_CONNECT store or read."""
    name, idx = key
    return (name, (idx[0] + k, *idx[1:]))


def _bool(v: object) -> bool:
    if isinstance(v, str):
        raise ASRuntimeError(f"a string {v!r} is not a condition")
    return v != 0


def _num(v: object, what: str) -> float:
    if isinstance(v, (str, FmtSpec)):
        raise ASRuntimeError(f"{what}: expected a number, got {v!r}")
    return v


def _arith(op: str) -> Callable[[object, object], object]:
    def add(a, b):
        if isinstance(a, str) and isinstance(b, str):
            return check_string(a + b)
        return _num(a, "+") + _num(b, "+")

    def div(a, b):
        b = _num(b, "/")
        if b == 0:
            raise ASRuntimeError("division by zero", values={"dividend": a})
        return _num(a, "/") / b

    def mod(a, b):
        b = _num(b, "MOD")
        if b == 0:
            raise ASRuntimeError("MOD by zero", values={"dividend": a})
        return math.fmod(_num(a, "MOD"), b)

    def power(a, b):
        try:
            return float(_num(a, "^") ** _num(b, "^"))
        except (OverflowError, ZeroDivisionError, TypeError) as err:
            raise ASRuntimeError(f"{a} ^ {b}: {err}") from err

    def rel(f):
        def cmp(a, b):
            if isinstance(a, str) != isinstance(b, str):
                raise ASRuntimeError(f"cannot compare {a!r} with {b!r}")
            return TRUE if f(a, b) else FALSE
        return cmp

    def bitwise(f):
        return lambda a, b: float(f(as_int(op, a), as_int(op, b)))

    table = {
        "+": add,
        "-": lambda a, b: _num(a, "-") - _num(b, "-"),
        "*": lambda a, b: _num(a, "*") * _num(b, "*"),
        "/": div, "MOD": mod, "^": power,
        "==": rel(lambda a, b: a == b), "<>": rel(lambda a, b: a != b),
        "<": rel(lambda a, b: a < b), ">": rel(lambda a, b: a > b),
        "<=": rel(lambda a, b: a <= b), ">=": rel(lambda a, b: a >= b),
        "BAND": bitwise(lambda a, b: a & b), "BOR": bitwise(lambda a, b: a | b),
        "BXOR": bitwise(lambda a, b: a ^ b),
        "XOR": lambda a, b: TRUE if _bool(a) != _bool(b) else FALSE,
    }
    return table[op]


def _fast_factory(op: Callable[[float, float], object]) -> Callable:
    """Return a compiler of ``left op right`` with a float fast path and ``slow`` for the
    rest (strings, errors)."""
    def make(left: Callable, right: Callable, slow: Callable) -> Callable:
        def binop(fr):
            a = left(fr)
            b = right(fr)
            if a.__class__ is float and b.__class__ is float:
                return op(a, b)
            return slow(a, b)
        return binop
    return make


def _div_fast(a: float, b: float) -> float:
    if b == 0:
        raise ASRuntimeError("division by zero", values={"dividend": a})
    return a / b


_FAST = {
    "+": _fast_factory(lambda a, b: a + b),
    "-": _fast_factory(lambda a, b: a - b),
    "*": _fast_factory(lambda a, b: a * b),
    "/": _fast_factory(_div_fast),
    "==": _fast_factory(lambda a, b: TRUE if a == b else FALSE),
    "<>": _fast_factory(lambda a, b: TRUE if a != b else FALSE),
    "<": _fast_factory(lambda a, b: TRUE if a < b else FALSE),
    ">": _fast_factory(lambda a, b: TRUE if a > b else FALSE),
    "<=": _fast_factory(lambda a, b: TRUE if a <= b else FALSE),
    ">=": _fast_factory(lambda a, b: TRUE if a >= b else FALSE),
}



class Access:
    """Mixin of :class:`~.compiler.Compiler`: needs ``self.interp`` and ``self.gen``."""

    # --- variables --------------------------------------------------------------------
    def _index(self, var) -> Callable | None:
        if not var.index:
            return None
        parts = [self.expr(e) for e in var.index]
        name = var.name

        def index(fr):
            idx = tuple(as_int(f"index of {name}", p(fr)) for p in parts)
            for i in idx:
                if not 0 <= i <= 9999:
                    raise ASRuntimeError(f"index {i} of {name} outside 0..9999")
            return idx
        return index

    @staticmethod
    def _f32_setter(ref: Callable, name: str) -> Callable:
        """Setter of a real variable under a single-precision profile (float32 stored)."""
        def set_f32(fr, value):
            if isinstance(value, str) or not isinstance(value, (int, float)):
                raise ASRuntimeError(f"cannot assign {value!r} to real variable {name}")
            d, key = ref(fr)
            d[key] = f32(value)
        return set_f32

    def ref(self, var: A.Var) -> Callable:
        """Return ``ref(frame) -> (dict, key)`` locating a real/string variable."""
        name = var.name
        index = self._index(var)
        g = self.interp.vals
        if not name.startswith("."):
            if index is None:
                const = (g, name)
                return lambda fr: const
            return lambda fr: (g, (name, index(fr)))
        if index is None:
            def local_ref(fr):
                alias = fr.alias.get(name)
                return alias if alias is not None else (fr.vals, name)
            return local_ref

        def local_elem(fr):
            alias = fr.alias.get(name)
            if alias is None:
                return fr.vals, (name, index(fr))
            d, base = alias
            if isinstance(base, tuple):
                raise ASRuntimeError(f"{name} is a scalar parameter, not an array")
            return d, (base, index(fr))
        return local_elem

    def setter(self, var: A.Var) -> Callable:
        ref = self.ref(var)
        is_str = var.is_string
        name = var.name
        kind = str if is_str else float
        if not is_str and getattr(self.interp, "single_precision", False):
            return self._f32_setter(ref, name)

        def bad(value):
            return ASRuntimeError(f"cannot assign {value!r} to "
                                  f"{'string' if is_str else 'real'} variable {name}")
        if var.index is None and not name.startswith("."):
            g = self.interp.vals

            def set_global(fr, value):
                if value.__class__ is not kind:
                    if isinstance(value, str) != is_str:
                        raise bad(value)
                    value = kind(value)
                g[name] = value
            return set_global
        if var.index is None:
            def set_local(fr, value):
                if value.__class__ is not kind:
                    if isinstance(value, str) != is_str:
                        raise bad(value)
                    value = kind(value)
                alias = fr.alias.get(name)
                if alias is None:
                    fr.vals[name] = value
                else:
                    alias[0][alias[1]] = value
            return set_local

        def set_var(fr, value):
            if value.__class__ is not kind:
                if isinstance(value, str) != is_str:
                    raise bad(value)
                value = kind(value)
            d, key = ref(fr)
            d[key] = value
        return set_var

    def getter(self, var: A.Var) -> Callable:
        ref = self.ref(var)
        name = var.name

        def undefined(key):
            shown = name
            if isinstance(key, tuple) and isinstance(key[1], tuple):
                shown = f"{name}[{','.join(map(str, key[1]))}]"
            return ASRuntimeError(f"variable {shown} is not defined")

        def get_var(fr):
            d, key = ref(fr)
            try:
                return d[key]
            except KeyError:
                raise undefined(key) from None
        if var.index is None and not name.startswith("."):
            g = self.interp.vals

            def get_global(fr):
                try:
                    return g[name]
                except KeyError:
                    raise undefined(name) from None
            return get_global
        if var.index is None:
            def get_local(fr):
                alias = fr.alias.get(name)
                try:
                    if alias is None:
                        return fr.vals[name]
                    return alias[0][alias[1]]
                except KeyError:
                    raise undefined(name if alias is None else alias[1]) from None
            return get_local
        return get_var

    # --- locations --------------------------------------------------------------------
    def loc_ref(self, loc: A.Loc) -> Callable:
        name = loc.name
        index = self._index(loc)
        g = self.interp.locs
        local = name.startswith(".")
        if index is None:
            if local:
                return lambda fr: (fr.locs, name)
            return lambda fr: (g, name)
        if local:
            return lambda fr: (fr.locs, (name, index(fr)))
        return lambda fr: (g, (name, index(fr)))

    def loc(self, node) -> Callable:
        """Compile a location expression to ``f(frame) -> Trans | JointVals``."""
        interp = self.interp
        if isinstance(node, A.Loc):
            ref = self.loc_ref(node)
            name = node.name

            def get_loc(fr):
                d, key = ref(fr)
                try:
                    return d[key]
                except KeyError:
                    raise ASRuntimeError(f"location variable {name} is not defined") from None
            return get_loc
        if isinstance(node, A.Bin) and node.op == "+":
            left, right = self.loc(node.left), self.loc(node.right)
            return lambda fr: V.compose(left(fr), right(fr))
        if isinstance(node, A.Un) and node.op == "-":
            operand = self.loc(node.operand)
            return lambda fr: V.inverse(operand(fr))
        if isinstance(node, A.Shift):
            base = self.loc(node.loc)
            offs = [self.expr(e) for e in node.offsets] + [lambda fr: 0.0] * \
                (3 - len(node.offsets))

            def shift(fr):
                t = base(fr)
                if not isinstance(t, V.Trans):
                    raise ASRuntimeError("SHIFT needs a transformation", values={"value": t})
                return t.shifted(*(_num(o(fr), "SHIFT") for o in offs))
            return shift
        if isinstance(node, A.Call):
            args = [self.expr(e) for e in node.args]
            name = node.name
            if name == "trans":
                return lambda fr: V.Trans.from_xyzoat([_num(a(fr), "TRANS") for a in args])
            if name == "#ppoint":
                return lambda fr: V.JointVals.from_values([_num(a(fr), "#PPOINT")
                                                           for a in args])
            if name == "null":
                return lambda fr: V.Trans.identity()
            if name in ("rx", "ry", "rz"):
                return lambda fr: V.rotation_trans(name, _num(args[0](fr), name.upper()))
            if name == "here":
                return lambda fr: interp.motion.here()
            if name == "#here":
                return lambda fr: interp.motion.here_joints()
            if name in ("dest", "#dest"):
                joints = name == "#dest"
                return lambda fr: interp.motion.destination(joints)
        raise ASRuntimeError(f"not a location: {node!r}")

    # --- expressions ------------------------------------------------------------------
    def expr(self, node) -> Callable:
        """Compile a real/string expression to ``f(frame) -> float | str``."""
        return self.gen.lambda_of(node)[0]

    def _closure_expr(self, node) -> Callable:
        """Compile an expression to a tree of closures (for what :mod:`pygen` calls)."""
        if isinstance(node, A.Num):
            v = float(node.value)
            return lambda fr: v
        if isinstance(node, A.Str):
            s = check_string(node.value)
            return lambda fr: s
        if isinstance(node, A.Empty):
            return lambda fr: 0.0
        if isinstance(node, A.Fmt):
            spec = FmtSpec(node.spec)
            return lambda fr: spec
        if isinstance(node, A.Var):
            return self.getter(node)
        if isinstance(node, A.ArrayRef):
            raise ASRuntimeError(f"{node.name}[] is only an argument of CALL")
        if isinstance(node, A.Un):
            operand = self.expr(node.operand)
            if node.op == "-":
                return lambda fr: -_num(operand(fr), "unary -")
            if node.op == "NOT":
                return lambda fr: FALSE if _bool(operand(fr)) else TRUE
            if node.op == "COM":
                return lambda fr: float(~as_int("COM", operand(fr)))
        if isinstance(node, A.Bin):
            left, right = self.expr(node.left), self.expr(node.right)
            if node.op == "AND":
                return lambda fr: TRUE if _bool(left(fr)) and _bool(right(fr)) else FALSE
            if node.op == "OR":
                return lambda fr: TRUE if _bool(left(fr)) or _bool(right(fr)) else FALSE
            f = _arith(node.op)
            if isinstance(node.left, A.Num) and isinstance(node.right, A.Num):
                try:
                    folded = f(float(node.left.value), float(node.right.value))
                except ASError:
                    folded = None  # the error belongs to run time (and its line)
                if folded is not None:
                    return lambda fr: folded
            fast = _FAST.get(node.op)
            if fast is not None:
                return fast(left, right, f)
            return lambda fr: f(left(fr), right(fr))
        if isinstance(node, A.Call):
            return self._func(node)
        raise ASRuntimeError(f"cannot evaluate {node!r}")

    def _func(self, node: A.Call) -> Callable:
        interp = self.interp
        name = node.name
        if name == "$decode":
            if not isinstance(node.args[0], A.Var) or not node.args[0].is_string:
                raise ASRuntimeError("$DECODE needs a string variable as first argument")
            src_get, src_set = self.getter(node.args[0]), self.setter(node.args[0])
            delim = self.expr(node.args[1])
            # $DECODE(source, delimiters) is mode 0: the characters up to a delimiter.
            mode = self.expr(node.args[2]) if len(node.args) > 2 else (lambda fr: 0.0)

            def decode(fr):
                d = delim(fr)
                if not isinstance(d, str):
                    raise ASRuntimeError("$DECODE delimiters must be a string")
                out, rest = _decode(src_get(fr), d, as_int("$DECODE mode", mode(fr)))
                src_set(fr, rest)
                return out
            return decode
        if name in ("dx", "dy", "dz"):
            loc = self.loc(node.args[0])
            k = "xyz".index(name[1])

            def component(fr):
                t = loc(fr)
                if not isinstance(t, V.Trans):
                    raise ASRuntimeError(f"{name.upper()} needs a transformation")
                return float(t.matrix[k, 3])
            return component
        if name == "distance":
            a, b = self.loc(node.args[0]), self.loc(node.args[1])

            def distance(fr):
                ta, tb = a(fr), b(fr)
                if not isinstance(ta, V.Trans) or not isinstance(tb, V.Trans):
                    raise ASRuntimeError("DISTANCE needs transformations")
                return float(((ta.matrix[:3, 3] - tb.matrix[:3, 3]) ** 2).sum() ** 0.5)
            return distance
        if name == "inrange":
            loc = self.loc(node.args[0])
            return lambda fr: interp.motion.inrange(loc(fr))
        builtin = FUNCTIONS[name]
        args = [self.expr(a) for a in node.args]
        fn = builtin.fn
        if len(args) == 1:
            a0 = args[0]
            return lambda fr: fn(interp, (a0(fr),))
        return lambda fr: fn(interp, [a(fr) for a in args])


