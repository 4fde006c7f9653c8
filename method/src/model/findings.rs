//! The paper's findings, one by one, checked against a reproduction's tables: for each, the
//! paper's numbers, this run's, and whether it holds. Read from the tables' JSON alone (the
//! files `poserefer reproduce` writes), so `findings.md` can be made again from them.
//!
//! The paper's numbers are those the project's copy of it gives (DESIGN.md and the issue that
//! asked for this table). A difference "holds" as significant at p < 0.05 in the paired t-test
//! over the seeds (df = n - 1 = 2 for three seeds: a small test, which the table says).

use serde_json::{Value, json};

/// The significance level of the findings' t-tests.
pub const ALPHA: f64 = 0.05;

/// The fused configuration whose floor the "fusion ≥ each singleton" finding checks, and its
/// text pathway alone (beyond the paper, issue 29).
pub const FUSED: &str = "PT_anchored";
/// See [`FUSED`].
pub const TEXT: &str = "T_anchored";

fn top1(t1: &Value, c: &str) -> Option<f64> {
    t1["rows"][c]["top1"]["mean"].as_f64()
}

fn gate(t1: &Value, c: &str) -> Option<f64> {
    t1["rows"][c]["alpha"]["mean"].as_f64()
}

fn cell(t: &Value, key: &str, group: &str, c: &str) -> Option<f64> {
    t[key][group]["rows"][c]["mean"].as_f64()
}

/// The t-test of `a` against `b` (either order; the sign follows `a - b`).
fn test(tt: &Value, a: &str, b: &str) -> Option<(f64, f64, f64)> {
    tt["tests"].as_array()?.iter().find_map(|x| {
        let (ta, tb) = (x["a"].as_str()?, x["b"].as_str()?);
        let (t, df, p) = (x["t"].as_f64()?, x["df"].as_f64()?, x["p"].as_f64()?);
        if ta == a && tb == b {
            Some((t, df, p))
        } else if ta == b && tb == a {
            Some((-t, df, p))
        } else {
            None
        }
    })
}

fn t_text(t: Option<(f64, f64, f64)>) -> String {
    t.map_or("no t-test".into(), |(t, df, p)| {
        format!("t({df:.0}) = {t:.2}, p = {p:.3}")
    })
}

fn pp(x: Option<f64>) -> String {
    x.map_or("–".into(), |x| format!("{x:.1}"))
}

fn signed(x: Option<f64>) -> String {
    x.map_or("–".into(), |x| format!("{x:+.1}"))
}

/// One finding: its name, the paper's numbers, this run's, and whether it holds (`None` when
/// this run lacks what it needs).
fn row(finding: &str, paper: &str, here: String, holds: Option<bool>) -> Value {
    json!({"finding": finding, "paper": paper, "here": here, "holds": holds})
}

/// The findings from Table 1, 2 and 3, the oracle and the t-tests (as `reproduce` writes them).
pub fn findings(t1: &Value, t2: &Value, t3: &Value, oracle: &Value, tt: &Value) -> Value {
    let mut rows = Vec::new();

    let (nocat, pt) = (gate(t1, "PT_nocat"), gate(t1, "PT"));
    rows.push(row(
        "gate flip",
        "PT_nocat α 0.837 → PT 0.222",
        format!(
            "PT_nocat α {} → PT {}",
            nocat.map_or("–".into(), |a| format!("{a:.3}")),
            pt.map_or("–".into(), |a| format!("{a:.3}"))
        ),
        nocat.zip(pt).map(|(a, b)| a > 0.5 && b < 0.5),
    ));

    let lead = |tier: &str| {
        cell(t2, "tiers", tier, "P")
            .zip(cell(t2, "tiers", tier, "T_minilm"))
            .map(|(p, t)| p - t)
    };
    let pointing = ["T1", "T2", "T5"];
    let other = ["T3", "T4"];
    let leads: Vec<(&str, Option<f64>)> = pointing
        .iter()
        .chain(&other)
        .map(|&t| (t, lead(t)))
        .collect();
    let holds = leads
        .iter()
        .map(|(t, d)| {
            d.map(|d| {
                if pointing.contains(t) {
                    d > 0.0
                } else {
                    d < 0.0
                }
            })
        })
        .collect::<Option<Vec<bool>>>()
        .map(|v| v.iter().all(|&b| b));
    rows.push(row(
        "complementarity",
        "pose leads on pointing tiers, text on non-pointing tiers",
        format!(
            "P − T_minilm: {}",
            leads
                .iter()
                .map(|(t, d)| format!("{t} {}", signed(*d)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        holds,
    ));

    let types = ["exact", "pronominal", "part"];
    let margins: Vec<(&str, Option<f64>)> = types
        .iter()
        .map(|&ty| {
            let f = cell(t3, "types", ty, "PT_minilm");
            let best = cell(t3, "types", ty, "P")
                .zip(cell(t3, "types", ty, "T_minilm"))
                .map(|(a, b)| a.max(b));
            (ty, f.zip(best).map(|(f, b)| f - b))
        })
        .collect();
    rows.push(row(
        "fusion wins everywhere",
        "PT_minilm above both singletons on every reference type",
        format!(
            "PT_minilm − the better of P and T_minilm: {}",
            margins
                .iter()
                .map(|(t, d)| format!("{t} {}", signed(*d)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        margins
            .iter()
            .map(|(_, d)| d.map(|d| d > 0.0))
            .collect::<Option<Vec<bool>>>()
            .map(|v| v.iter().all(|&b| b)),
    ));

    let significant_above = |a: &str, b: &str, diff: Option<f64>| {
        let t = test(tt, a, b);
        let holds = diff.zip(t).map(|(d, (_, _, p))| d > 0.0 && p < ALPHA);
        (t, holds)
    };
    let d = top1(t1, "PT_minilm")
        .zip(top1(t1, "PT"))
        .map(|(a, b)| a - b);
    let (t, holds) = significant_above("PT_minilm", "PT", d);
    rows.push(row(
        "frozen vs learned",
        "PT_minilm above PT by 3.7 (t(2) = 12.4)",
        format!("PT_minilm − PT {} ({})", signed(d), t_text(t)),
        holds,
    ));

    let o = oracle["top1"]["mean"].as_f64();
    let d = top1(t1, "PT_minilm").zip(o).map(|(a, b)| a - b);
    let (t, holds) = significant_above("PT_minilm", super::tables::ORACLE, d);
    rows.push(row(
        "beyond selection",
        "PT_minilm above the singleton oracle by 4.3",
        format!(
            "PT_minilm − oracle {} (oracle {}; {})",
            signed(d),
            pp(o),
            t_text(t)
        ),
        holds,
    ));

    let equal = |a: &str, b: &str| {
        let d = top1(t1, a).zip(top1(t1, b)).map(|(x, y)| x - y);
        let t = test(tt, a, b);
        (d, t, t.filter(|_| d.is_some()).map(|(_, _, p)| p >= ALPHA))
    };
    let (d, t, holds) = equal("PT_minilm_both", "PT_minilm");
    rows.push(row(
        "no pose gain from MiniLM",
        "PT_minilm_both ≈ PT_minilm",
        format!("PT_minilm_both − PT_minilm {} ({})", signed(d), t_text(t)),
        holds,
    ));
    let (d, t, holds) = equal("T", "T_minilm");
    rows.push(row(
        "text tables equivalent",
        "T ≈ T_minilm (p = 0.32)",
        format!("T − T_minilm {} ({})", signed(d), t_text(t)),
        holds,
    ));

    let text = |ty: &str| cell(t3, "types", ty, "T_minilm");
    let chance = |ty: &str| cell(t3, "types", ty, "Random");
    let (ex, pron, part) = (text("exact"), text("pronominal"), text("part"));
    let holds = [(pron, chance("pronominal")), (part, chance("part"))]
        .iter()
        .map(|(t, c)| t.zip(*c).zip(ex).map(|((t, c), e)| t > c && t < e))
        .collect::<Option<Vec<bool>>>()
        .map(|v| v.iter().all(|&b| b));
    rows.push(row(
        "text carries some information without the noun",
        "T_minilm: exact 37.4, pronominal 17.3, partitive 17.9",
        format!(
            "T_minilm: exact {}, pronominal {}, partitive {} (chance {} / {} / {})",
            pp(ex),
            pp(pron),
            pp(part),
            pp(chance("exact")),
            pp(chance("pronominal")),
            pp(chance("part"))
        ),
        holds,
    ));
    // Beyond the paper (issue 29): the fused model at least as good as each of its singleton
    // pathways on every reference type and every tier.
    let (fused, pose, text) = (FUSED, "P", TEXT);
    let groups: Vec<(&str, &str, &Value)> = types
        .iter()
        .map(|&ty| ("types", ty, t3))
        .chain(
            ["T1", "T2", "T3", "T4", "T5"]
                .iter()
                .map(|&t| ("tiers", t, t2)),
        )
        .collect();
    let margins: Vec<(&str, Option<f64>)> = groups
        .iter()
        .map(|&(key, g, t)| {
            let best = cell(t, key, g, pose)
                .zip(cell(t, key, g, text))
                .map(|(a, b)| a.max(b));
            (g, cell(t, key, g, fused).zip(best).map(|(f, b)| f - b))
        })
        .collect();
    rows.push(row(
        "fusion ≥ each singleton per type and tier",
        "beyond the paper (the paper's fusion wins on every type)",
        format!(
            "{fused} − the better of {pose} and {text}: {}",
            margins
                .iter()
                .map(|(g, d)| format!("{g} {}", signed(*d)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        margins
            .iter()
            .map(|(_, d)| d.map(|d| d >= 0.0))
            .collect::<Option<Vec<bool>>>()
            .map(|v| v.iter().all(|&b| b)),
    ));
    json!({
        "significance": ALPHA,
        "seeds": t1["seeds"],
        "epochs": t1["epochs"],
        "findings": rows,
    })
}

/// The findings as a Markdown table.
pub fn findings_md(f: &Value) -> String {
    let mut s = String::from("| finding | paper | stand-in | holds |\n|---|---|---|---|\n");
    for r in f["findings"].as_array().into_iter().flatten() {
        let holds = match r["holds"].as_bool() {
            Some(true) => "yes",
            Some(false) => "no",
            None => "–",
        };
        s += &format!(
            "| {} | {} | {} | {holds} |\n",
            r["finding"].as_str().unwrap_or(""),
            r["paper"].as_str().unwrap_or(""),
            r["here"].as_str().unwrap_or("")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn tables(pt_minus_ptminilm_t: f64, p: f64) -> (Value, Value, Value, Value, Value) {
        let r = |m: f64| json!({"mean": m, "std": 0.1});
        let t1 = json!({"seeds": 3, "epochs": 50, "rows": {
            "P": {"top1": r(30.0)}, "T": {"top1": r(27.0)}, "T_minilm": {"top1": r(28.0)},
            "PT_nocat": {"top1": r(29.0), "alpha": {"mean": 0.84}},
            "PT": {"top1": r(45.0), "alpha": {"mean": 0.22}},
            "PT_minilm": {"top1": r(48.7)}, "PT_minilm_both": {"top1": r(49.0)}}});
        let g = |p: f64, t: f64| {
            json!({"rows": {"P": r(p), "T_minilm": r(t), "PT_minilm": r(p.max(t) + 5.0), "Random": r(2.0),
                                              "T_anchored": r(t + 1.0), "PT_anchored": r(p.max(t + 1.0))}})
        };
        let t2 = json!({"tiers": {"T1": g(40.0, 20.0), "T2": g(35.0, 25.0), "T5": g(45.0, 20.0), "T3": g(20.0, 30.0), "T4": g(10.0, 35.0)}});
        let t3 = json!({"types": {"exact": g(30.0, 37.0), "pronominal": g(30.0, 17.0), "part": g(30.0, 18.0)}});
        let oracle = json!({"top1": {"mean": 44.4}});
        let tt = json!({"tests": [
            {"a": "PT", "b": "PT_minilm", "t": pt_minus_ptminilm_t, "df": 2.0, "p": p},
            {"a": "PT_minilm", "b": "oracle", "t": 9.0, "df": 2.0, "p": 0.01},
            {"a": "PT_minilm_both", "b": "PT_minilm", "t": 0.5, "df": 2.0, "p": 0.6},
            {"a": "T", "b": "T_minilm", "t": -1.1, "df": 2.0, "p": 0.32}]});
        (t1, t2, t3, oracle, tt)
    }

    fn tt0() -> Value {
        tables(-12.4, 0.006).4
    }

    fn holds(f: &Value) -> Vec<Option<bool>> {
        f["findings"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["holds"].as_bool())
            .collect()
    }

    #[test]
    fn the_papers_pattern_holds_every_finding() {
        let (t1, t2, t3, o, tt) = tables(-12.4, 0.006);
        let f = findings(&t1, &t2, &t3, &o, &tt);
        assert_eq!(holds(&f), vec![Some(true); 9], "{f:#}");
        let md = findings_md(&f);
        assert!(md.contains("| frozen vs learned | PT_minilm above PT by 3.7 (t(2) = 12.4) | PT_minilm − PT +3.7 (t(2) = 12.40, p = 0.006) | yes |"), "{md}");
    }

    #[test]
    fn a_finding_that_does_not_hold_says_no() {
        // PT above PT_minilm: frozen vs learned fails; and a non-significant difference too.
        let (mut t1, t2, t3, o, tt) = tables(-12.4, 0.2);
        let f = findings(&t1, &t2, &t3, &o, &tt);
        assert_eq!(holds(&f)[3], Some(false), "p = 0.2 is not significant");
        t1["rows"]["PT"]["alpha"]["mean"] = json!(0.6);
        let f = findings(&t1, &t2, &t3, &o, &tt);
        assert_eq!(holds(&f)[0], Some(false), "no flip");
        t1["rows"].as_object_mut().unwrap().remove("PT_minilm_both");
        let f = findings(&t1, &t2, &t3, &o, &tt);
        assert_eq!(holds(&f)[5], None, "no row, no verdict");
        let (t1, t2, mut t3, o, _) = tables(-12.4, 0.006);
        let f = findings(&t1, &t2, &t3, &o, &json!({"tests": []}));
        assert_eq!(holds(&f)[3], None, "no t-test, no verdict");
        // The fused model below its pose pathway on one type: the floor does not hold.
        t3["types"]["part"]["rows"]["PT_anchored"] = json!({"mean": 29.9, "std": 0.1});
        let f = findings(&t1, &t2, &t3, &o, &tt0());
        assert_eq!(holds(&f)[8], Some(false), "{f:#}");
        assert!(
            f["findings"][8]["here"]
                .as_str()
                .unwrap()
                .contains("part -0.1"),
            "{f:#}"
        );
    }
}
