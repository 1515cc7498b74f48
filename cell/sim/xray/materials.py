"""The material library of the X-ray twin: what flat WEEE devices, their batteries and the belt are made of.

A material is a chemical formula (an element, a compound, or the atom ratios of a mixture) and a bulk density;
``xraydb.material_mu(formula, energy_eV, density)`` turns it into a linear attenuation coefficient. Mixtures
are written down as mass fractions of their components, the way composition is reported, and converted to
one formula by :func:`mixture_formula`. Densities are DESIGN.md §8's where it gives one; every other choice
says where it comes from beside it. Compositions of battery internals are representative effective
mixtures chosen here (component mass fractions of the order reported for such cells), not measurements of a
particular product: they fix the attenuation to within the spread between real products, which is enough for
the twin's images and for the material ratio of DESIGN.md §8, and no more.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import xraydb  # type: ignore[import-untyped]


@dataclass(frozen=True)
class Material:
    """A homogeneous material: a formula xraydb can parse and its bulk density (g/cm³)."""

    name: str
    formula: str
    density_g_cm3: float


def mixture_formula(mass_fractions: Mapping[str, float]) -> str:
    """One formula whose atom ratios are those of the mixture of the given components by mass.

    Each key is a formula (``"LiCoO2"``, ``"Cu"``), each value its mass fraction; the fractions are
    normalised, so they need not sum to 1 exactly. The result gives moles of each element per 100 g of the
    mixture, which xraydb reads like any formula (only ratios matter to ``material_mu``).
    """
    total = sum(mass_fractions.values())
    if total <= 0.0 or any(w < 0.0 for w in mass_fractions.values()):
        raise ValueError("mass fractions must be non-negative and not all zero")
    moles: dict[str, float] = {}
    for formula, fraction in mass_fractions.items():
        atoms: dict[str, float] = xraydb.chemparse(formula)
        molar_mass_g = sum(n * xraydb.atomic_mass(el) for el, n in atoms.items())
        for el, n in atoms.items():
            moles[el] = moles.get(el, 0.0) + 100.0 * (fraction / total) * n / molar_mass_g
    return "".join(f"{el}{n:.6f}" for el, n in moles.items() if n > 0.0)


# --- components used in several mixtures --------------------------------------------------------------
# ABS as its usual repeat-unit formula (acrylonitrile : butadiene : styrene ≈ 1 : 1 : 1 → C15H17N);
# bisphenol-A polycarbonate C16H14O3.
_ABS = "C15H17N"
_PC = "C16H14O3"
# Li-ion electrolyte: 1 M LiPF6 in EC (C3H4O3) / DMC (C3H6O3); separator polyethylene (C2H4);
# binder PVDF (C2H2F2).
_ELECTROLYTE = {"LiPF6": 0.12, "C3H4O3": 0.50, "C3H6O3": 0.38}
# E-glass fibre (boro-alumino-silicate, typical oxide mass fractions of E-glass).
_E_GLASS = mixture_formula({"SiO2": 0.55, "CaO": 0.22, "Al2O3": 0.14, "B2O3": 0.08, "MgO": 0.01})


# --- the library ---------------------------------------------------------------------------------------
# Housing: PC/ABS blend, 50/50 by mass; DESIGN.md §8: ABS/PC 1.05–1.2 g/cm³ → 1.1.
ABS_PC = Material("abs_pc", mixture_formula({_ABS: 0.5, _PC: 0.5}), 1.10)

# Aluminium frame: pure Al, 2.70 g/cm³ (DESIGN.md §8).
ALUMINIUM = Material("aluminium", "Al", 2.70)

# Cover glass: soda-lime float glass, typical oxide mass fractions (SiO2 73, Na2O 14, CaO 9, MgO 4 %);
# DESIGN.md §8 gives 2.4 g/cm³ (soda-lime is 2.4–2.5; aluminosilicate phone glass ≈ 2.4).
COVER_GLASS = Material(
    "cover_glass", mixture_formula({"SiO2": 0.73, "Na2O": 0.14, "CaO": 0.09, "MgO": 0.04}), 2.40)

# FR-4 laminate: ≈ 55 % E-glass, 45 % epoxy by mass, the epoxy a DGEBA resin (C21H24O4) with the
# brominated flame retardant TBBPA (C15H12Br4O2) that makes it "FR" (≈ 8 % Br in the laminate). Copper
# layers are separate COPPER path length. DESIGN.md §8: 1.9 g/cm³.
FR4 = Material("fr4", mixture_formula({_E_GLASS: 0.55, "C21H24O4": 0.31, "C15H12Br4O2": 0.14}), 1.90)

# Copper traces, foils and coils: pure Cu, 8.96 g/cm³.
COPPER = Material("copper", "Cu", 8.96)

# Steel (screws, cans, shields): taken as iron; DESIGN.md §8: steel 7.9 g/cm³.
STEEL = Material("steel", "Fe", 7.90)

# Li-ion pouch cell stack (LiCoO2 / graphite, the phone and power-bank chemistry), mass fractions of the
# order reported for such cells: LiCoO2 38 %, graphite 20 %, Cu foil 14 %, Al foil 7 %, electrolyte 15 %,
# PE separator 4 %, PVDF binder 2 %. DESIGN.md §8: stack density ≈ 2.5 g/cm³.
LI_ION_POUCH = Material(
    "li_ion_pouch",
    mixture_formula({
        "LiCoO2": 0.38, "C": 0.20, "Cu": 0.14, "Al": 0.07, mixture_formula(_ELECTROLYTE): 0.15,
        "C2H4": 0.04, "C2H2F2": 0.02,
    }),
    2.50,
)

# 18650 jelly roll (NMC111 / graphite, the usual chemistry of laptop and power-tool cells): the pouch
# stack's fractions with LiNi⅓Mn⅓Co⅓O2 as cathode. DESIGN.md §8: jelly roll ≈ 2.6 g/cm³.
JELLY_ROLL_18650 = Material(
    "jelly_roll_18650",
    mixture_formula({
        "LiNi0.3333Mn0.3333Co0.3333O2": 0.38, "C": 0.20, "Cu": 0.14, "Al": 0.07,
        mixture_formula(_ELECTROLYTE): 0.15, "C2H4": 0.04, "C2H2F2": 0.02,
    }),
    2.60,
)

# Button-cell (CR2032) cathode: pressed MnO2 pellet with ≈ 7 % carbon and 3 % PTFE binder. Crystalline
# MnO2 is ≈ 5.0 g/cm³; a pressed pellet keeps ≈ 35 % porosity → 3.2 g/cm³ (an estimate).
MNO2_CATHODE = Material("mno2_cathode", mixture_formula({"MnO2": 0.90, "C": 0.07, "C2F4": 0.03}), 3.20)

# Silver-oxide button-cell (SR626 and the other SR types) cathode: a pressed pellet of Ag2O with ≈ 5 %
# graphite. Crystalline Ag2O is 7.14 g/cm³; a pressed pellet keeps ≈ 20 % porosity → 5.7 g/cm³ (an
# estimate). Its anode is gelled zinc powder in KOH, the alkaline cells' ALKALINE_ANODE.
SILVER_OXIDE_CATHODE = Material("silver_oxide_cathode", mixture_formula({"Ag2O": 0.95, "C": 0.05}), 5.70)

# Lithium metal anode of a CR2032: Li, 0.534 g/cm³.
LITHIUM = Material("lithium", "Li", 0.534)

# NdFeB magnets (speakers, vibration motors): Nd2Fe14B; DESIGN.md §8: 7.5 g/cm³.
NDFEB = Material("ndfeb", "Nd2Fe14B", 7.50)

# Zinc (cans of zinc-carbon cells, zinc sheet): pure Zn, 7.14 g/cm³.
ZINC = Material("zinc", "Zn", 7.14)

# Alkaline AA/AAA anode: gelled zinc powder, ≈ 68 % Zn, 12 % KOH, 19 % water, 1 % gelling agent
# (polyacrylate, taken as C3H4O2). Density from those fractions: 1/(0.68/7.14 + 0.32/1.3) ≈ 2.9 g/cm³.
ALKALINE_ANODE = Material(
    "alkaline_anode", mixture_formula({"Zn": 0.68, "KOH": 0.12, "H2O": 0.19, "C3H4O2": 0.01}), 2.90)

# Alkaline AA/AAA cathode: electrolytic MnO2 with ≈ 8 % graphite, wetted with ≈ 10 % KOH solution
# (KOH 35 %, water 65 %); pressed rings ≈ 3.2 g/cm³ (same porosity argument as MNO2_CATHODE).
ALKALINE_CATHODE = Material(
    "alkaline_cathode",
    mixture_formula({"MnO2": 0.82, "C": 0.08, "KOH": 0.035, "H2O": 0.065}),
    3.20,
)

# Conveyor belt: PVC-covered polyester-fabric belt, taken as PVC (C2H3Cl); plasticised to rigid PVC is
# 1.3–1.45 g/cm³ and polyester ≈ 1.38 → 1.35.
BELT_PVC = Material("belt_pvc", "C2H3Cl", 1.35)

# Detector sensor: cadmium telluride, 5.85 g/cm³ (direct-conversion photon-counting detectors use CdTe).
CDTE = Material("cdte", "CdTe", 5.85)

LIBRARY: Mapping[str, Material] = {
    m.name: m
    for m in (
        ABS_PC, ALUMINIUM, COVER_GLASS, FR4, COPPER, STEEL, LI_ION_POUCH, JELLY_ROLL_18650, MNO2_CATHODE,
        SILVER_OXIDE_CATHODE, LITHIUM, NDFEB, ZINC, ALKALINE_ANODE, ALKALINE_CATHODE, BELT_PVC,
    )
}
"""Every material a device may contain, by name (the sensor is not one of them)."""
