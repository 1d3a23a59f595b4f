"""DSSAT input files for the embedded default site, written from figures the project holds.

DSSAT's published values for Gainesville (soil IBMZ910014, the UFGA8201 field and initial
conditions, the station's monthly climate and WGEN parameters) live in ``sites/florida.json``;
these writers turn them into a FileX, a soil profile and a climate file, so that the default
environment runs on a fresh machine without DSSAT's data repository.
"""

from __future__ import annotations

import datetime as dt

from lmag_core.dssat.filex import yyddd


def _f(x: float, width: int, digits: int) -> str:
    return f"{x:{width}.{digits}f}"


def soil_text(s: dict) -> str:
    cols = s["columns"]
    lines = [
        f"*SOILS: lmag embedded profile\n\n*{s['id']}  Gainesville -99     {int(s['layers'][-1][0]):>3} {s['name']}",
        "@SITE        COUNTRY          LAT     LONG SCS FAMILY",
        f" Gainesville USA           29.630  -82.370 {s['family']}",
        "@ SCOM  SALB  SLU1  SLDR  SLRO  SLNF  SLPF  SMHB  SMPX  SMKE",
        f"   -99 {_f(s['albedo'], 5, 2)} {_f(s['slu1'], 5, 1)} {_f(s['drainage'], 5, 2)} {_f(s['runoff_curve'], 5, 1)}"
        f" {_f(s['slnf'], 5, 2)} {_f(s['slpf'], 5, 2)} IB001 IB001 IB001",
        "@  SLB  SLMH  SLLL  SDUL  SSAT  SRGF  SSKS  SBDM  SLOC  SLCL  SLSI  SLCF  SLNI  SLHW  SLHB  SCEC  SADC",
    ]
    for i, row in enumerate(s["layers"]):
        v = dict(zip(cols, row, strict=True))
        cec = _f(s["cec_top"], 5, 1) if i == 0 else "  -99"
        lines.append(
            f"{int(v['depth_cm']):>6}   -99 {_f(v['ll'], 5, 3)} {_f(v['dul'], 5, 3)} {_f(v['sat'], 5, 3)} "
            f"{_f(v['srgf'], 5, 3)}   -99 {_f(v['bd'], 5, 2)} {_f(v['oc_pct'], 5, 2)}"
            + "   -99" * 6
            + f" {cec}   -99"
        )
    return "\n".join(lines) + "\n"


def climate_text(c: dict) -> str:
    monthly = c["monthly"]
    sray = sum(m[0] for m in monthly) / 12
    tmxy = sum(m[1] for m in monthly) / 12
    tmny = sum(m[2] for m in monthly) / 12
    raiy = sum(m[3] for m in monthly)
    lines = [
        "*CLIMATE : Gainesville, Florida, USA (lmag embedded)",
        "",
        "@ INSI      LAT     LONG  ELEV   TAV   AMP  SRAY  TMXY  TMNY  RAIY",
        f"  {c['station']}  {_f(c['lat'], 7, 3)}  {_f(c['long'], 7, 3)} {int(c['elev_m']):>5} {_f(c['tav'], 5, 1)}"
        f" {_f(c['amp'], 5, 1)} {_f(sray, 5, 1)} {_f(tmxy, 5, 1)} {_f(tmny, 5, 1)} {int(round(raiy)):>5}",
        "@START  DURN  ANGA  ANGB REFHT WNDHT SOURCE",
        "  1958    49  0.25  0.50   2.0   3.0 Calculated_from_daily_data",
        "@ GSST  GSDU",
        "     1   365",
        "",
        "*MONTHLY AVERAGES",
        "@  MTH  SAMN  XAMN  NAMN  RTOT  RNUM  SHMN  AMTH  BMTH",
    ]
    for i, (srad, tmax, tmin, rain, days) in enumerate(monthly):
        lines.append(
            f"{i + 1:>6} {_f(srad, 5, 1)} {_f(tmax, 5, 1)} {_f(tmin, 5, 1)} {_f(rain, 5, 1)} {_f(days, 5, 1)}"
            "   -99 0.250 0.500"
        )
    lines += ["", "*WGEN PARAMETERS"]
    lines += ["@  MTH  SDMN  SDSD  SWMN  SWSD  XDMN  XDSD  XWMN  XWSD  NAMN  NASD ALPHA  RTOT   PDW  RNUM"]
    for i, w in enumerate(c["wgen"]):
        p = dict(zip(c["wgen_columns"], w, strict=True))
        rain, days = monthly[i][3], monthly[i][4]
        lines.append(
            f"{i + 1:>6}"
            + "".join(f" {_f(p[k], 5, 1)}" for k in ("SDMN", "SDSD", "SWMN", "SWSD", "XDMN", "XDSD", "XWMN", "XWSD"))
            + f" {_f(p['NAMN'], 5, 1)} {_f(p['NASD'], 5, 1)} {_f(p['ALPHA'], 5, 3)} {_f(rain, 5, 1)}"
            f" {_f(p['PDW'], 5, 3)} {_f(days, 5, 1)}"
        )
    return "\n".join(lines) + "\n"


def experiment_text(fig: dict) -> str:
    site, soil, ic, pl, cu = fig["site"], fig["soil"], fig["initial_conditions"], fig["planting"], fig["cultivar"]
    ic_date = dt.date.fromisoformat(ic["date"])
    pl_date = dt.date.fromisoformat(pl["date"])
    lines = [
        "*EXP.DETAILS: LMAG8201MZ lmag embedded Gainesville field",
        "",
        "*TREATMENTS                        -------------FACTOR LEVELS------------",
        "@N R O C TNAME.................... CU FL SA IC MP MI MF MR MC MT ME MH SM",
        " 1 1 0 0 embedded default           1  1  0  1  1  0  0  0  0  0  0  0  1",
        "",
        "*CULTIVARS",
        "@C CR INGENO CNAME",
        f" 1 MZ {cu['id']} {cu['name']}",
        "",
        "*FIELDS",
        "@L ID_FIELD WSTA....  FLSA  FLOB  FLDT  FLDD  FLDS  FLST SLTX  SLDP  ID_SOIL    FLNAME",
        f" 1 {site['field_id']} {fig['climate']['station']}       -99     0 DR000     0     0 00000 -99  "
        f"  {int(soil['layers'][-1][0]):>3}  {soil['id']} lmag",
        "@L ...........XCRD ...........YCRD .....ELEV .............AREA .SLEN .FLWR .SLAS FLHST FHDUR",
        f" 1 {site['lat']:>15.4f} {site['long']:>15.4f} {site['elev_m']:>9}                 0     0     0     0   -99   -99",
        "",
        "*INITIAL CONDITIONS",
        "@C   PCR ICDAT  ICRT  ICND  ICRN  ICRE  ICWD ICRES ICREN ICREP ICRIP ICRID ICNAME",
        f" 1    {ic['previous_crop']} {yyddd(ic_date)} {ic['root_wt_kg_ha']:>5}     0     1     1   -99 "
        f"{ic['residue_kg_ha']:>5} {ic['residue_n_pct']:>5}     0 {ic['residue_incorporation_pct']:>5} "
        f"{ic['residue_depth_cm']:>5} -99",
        "@C  ICBL  SH2O  SNH4  SNO3",
    ]
    for row in ic["layers"]:
        v = dict(zip(ic["columns"], row, strict=True))
        lines.append(f" 1 {int(v['depth_cm']):>5} {v['sh2o']:>5} {v['snh4_ppm']:>5} {v['sno3_ppm']:>5}")
    lines += [
        "",
        "*PLANTING DETAILS",
        "@P PDATE EDATE  PPOP  PPOE  PLME  PLDS  PLRS  PLRD  PLDP  PLWT  PAGE  PENV  PLPH  SPRL                        PLNAME",
        f" 1 {yyddd(pl_date)}   -99 {pl['plants_m2']:>5} {pl['plants_m2']:>5}     {pl['method']}     {pl['distribution']}"
        f" {pl['row_spacing_cm']:>5}     0 {pl['depth_cm']:>5}   -99   -99   -99   -99     0                        -99",
        "",
    ]
    return "\n".join(lines) + "\n"
