"""LIBERO task files (BDDL): the instruction, the scene's objects and regions, the goal predicates.

A BDDL problem is one s-expression. We read the parts the annotation needs without the bddl
package or the simulator, so listing and planning stay cheap and testable:

    (:language Pick the akita black bowl ... and place it on the plate)
    (:objects akita_black_bowl_1 akita_black_bowl_2 - akita_black_bowl  plate_1 - plate)
    (:fixtures main_table - table  wooden_cabinet_1 - wooden_cabinet)
    (:regions (middle_region (:target wooden_cabinet_1)) ...)
    (:goal (And (On akita_black_bowl_1 plate_1) (Open wooden_cabinet_1_middle_region)))

Region arguments are written `<target>_<region>` (wooden_cabinet_1_middle_region,
main_table_stove_front_region); `resolve_region` splits them back.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

Sexp = str | list["Sexp"]

# Canonical spelling of LIBERO's goal predicates (files write Turnon / TurnOn / turnon ...).
PREDICATES = {"on": "On", "in": "In", "open": "Open", "close": "Close", "turnon": "TurnOn", "turnoff": "TurnOff",
              "up": "Up", "stack": "Stack", "incontact": "InContact"}
# Fixture categories that are the stage, not things to look at or plan about.
STAGE_CATEGORIES = {"table", "floor", "kitchen_table", "living_room_table", "study_table", "coffee_table"}
_TOKEN = re.compile(r"\(|\)|[^\s()]+")


class BDDLError(ValueError):
    """The text is not a LIBERO BDDL problem we can read."""


@dataclass(frozen=True)
class Region:
    name: str  # as predicates write it: <target>_<region>
    target: str
    region: str


@dataclass(frozen=True)
class Task:
    """What the annotation needs from one BDDL problem."""

    problem: str
    language: str
    objects: dict[str, str]  # instance -> category, in file order
    fixtures: dict[str, str]
    regions: dict[str, Region]
    goal: list[tuple[str, ...]]
    init: list[tuple[str, ...]] = field(default_factory=list)
    objects_of_interest: list[str] = field(default_factory=list)

    @property
    def scene_objects(self) -> list[str]:
        """Movable objects, then fixtures other than the table: the names boxes are given for."""
        return list(self.objects) + [f for f, c in self.fixtures.items() if c not in STAGE_CATEGORIES]

    def category(self, name: str) -> str | None:
        return self.objects.get(name) or self.fixtures.get(name)


def tokenize(text: str) -> list[str]:
    text = re.sub(r";[^\n]*", "", text)  # comments
    return _TOKEN.findall(text)


def parse_sexp(text: str) -> Sexp:
    tokens = tokenize(text)
    if not tokens:
        raise BDDLError("empty file")
    stack: list[list[Sexp]] = [[]]
    for tok in tokens:
        if tok == "(":
            stack.append([])
        elif tok == ")":
            if len(stack) == 1:
                raise BDDLError("unbalanced ')'")
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(tok)
    if len(stack) != 1:
        raise BDDLError(f"{len(stack) - 1} unclosed '('")
    top = stack[0]
    if len(top) != 1 or not isinstance(top[0], list):
        raise BDDLError("expected a single (define ...) expression")
    return top[0]


def _section(root: list[Sexp], key: str) -> list[Sexp] | None:
    for item in root:
        if isinstance(item, list) and item and item[0] == key:
            return item
    return None


def _typed_names(section: list[Sexp] | None) -> dict[str, str]:
    """`a b - type c - type2` -> {a: type, b: type, c: type2}."""
    out: dict[str, str] = {}
    if section is None:
        return out
    pending: list[str] = []
    items = [s for s in section[1:] if isinstance(s, str)]
    i = 0
    while i < len(items):
        if items[i] == "-":
            if i + 1 >= len(items):
                raise BDDLError(f"a '-' without a type in {section[0]}")
            for name in pending:
                out[name] = items[i + 1]
            pending = []
            i += 2
        else:
            pending.append(items[i])
            i += 1
    if pending:
        raise BDDLError(f"names without a type in {section[0]}: {pending}")
    return out


def _predicate(expr: Sexp) -> tuple[str, ...]:
    if not isinstance(expr, list) or not expr or not all(isinstance(a, str) for a in expr):
        raise BDDLError(f"expected a flat predicate like (On a b), got {render_sexp(expr)}")
    name = str(expr[0])
    return (PREDICATES.get(name.lower(), name), *[str(a) for a in expr[1:]])


def _conjunction(section: list[Sexp] | None) -> list[tuple[str, ...]]:
    if section is None:
        return []
    body = section[1:]
    if len(body) == 1 and isinstance(body[0], list) and body[0] and isinstance(body[0][0], str) and body[0][0].lower() == "and":
        body = body[0][1:]
    return [_predicate(e) for e in body]


def render_sexp(expr: Sexp) -> str:
    return expr if isinstance(expr, str) else "(" + " ".join(render_sexp(e) for e in expr) + ")"


def parse_task(text: str) -> Task:
    root = parse_sexp(text)
    if not root or root[0] != "define":
        raise BDDLError("the file does not start with (define (problem ...))")
    problem_sec = next((s for s in root[1:] if isinstance(s, list) and s and s[0] == "problem"), None)
    problem = str(problem_sec[1]) if problem_sec and len(problem_sec) > 1 else ""
    language_sec = _section(root, ":language")
    if language_sec is None or len(language_sec) < 2:
        raise BDDLError("no (:language ...) instruction")
    language = " ".join(render_sexp(s) for s in language_sec[1:])
    regions: dict[str, Region] = {}
    reg_sec = _section(root, ":regions")
    for reg in (reg_sec or [])[1:]:
        if isinstance(reg, list) and reg and isinstance(reg[0], str):
            target = _section(reg, ":target")
            if target is not None and len(target) > 1 and isinstance(target[1], str):
                full = f"{target[1]}_{reg[0]}"
                regions[full] = Region(full, target[1], str(reg[0]))
    goal = _conjunction(_section(root, ":goal"))
    if not goal:
        raise BDDLError("no goal predicates in (:goal ...)")
    interest = _section(root, ":obj_of_interest")
    return Task(
        problem=problem,
        language=language,
        objects=_typed_names(_section(root, ":objects")),
        fixtures=_typed_names(_section(root, ":fixtures")),
        regions=regions,
        goal=goal,
        init=_conjunction(_section(root, ":init")),
        objects_of_interest=[str(s) for s in (interest or [])[1:] if isinstance(s, str)],
    )


def read_task(path: Path) -> Task:
    try:
        return parse_task(Path(path).read_text())
    except BDDLError as exc:
        raise BDDLError(f"{path}: {exc}") from None


def resolve_region(task: Task, name: str) -> tuple[str, str | None]:
    """(object, region) an argument refers to: ('wooden_cabinet_1', 'middle_region') for a
    region, ('plate_1', None) for an object."""
    if name in task.regions:
        r = task.regions[name]
        return r.target, r.region
    if task.category(name) is not None:
        return name, None
    for target in sorted(list(task.objects) + list(task.fixtures), key=len, reverse=True):
        if name.startswith(target + "_"):
            return target, name[len(target) + 1:]
    raise BDDLError(f"goal argument {name!r} is neither an object, a fixture nor a region of the task")
