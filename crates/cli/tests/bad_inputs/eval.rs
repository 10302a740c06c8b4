//! The rows of `posekit eval`.

use super::*;

pub const CASES: &[Case] = &[
    Case {
        name: "eval: an empty results file",
        setup: |d| write(d, "r.csv", ""),
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 3,
        said: Said::Error,
        says: &[
            "r.csv: no estimate matched a ground-truth instance of split test",
            "--allow-unmatched accepts it",
        ],
    },
    Case {
        name: "eval: a header and no rows",
        setup: |d| write(d, "r.csv", RESULTS_HEADER),
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 3,
        said: Said::Error,
        says: &["r.csv: no estimate matched"],
    },
    Case {
        name: "eval: the ids of another dataset",
        setup: |d| {
            write(
                d,
                "r.csv",
                &format!("{RESULTS_HEADER}5,0,1,1,1 0 0 0 1 0 0 0 1,0 0 500,-1\n"),
            )
        },
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 3,
        said: Said::Error,
        says: &["r.csv: no estimate matched", "ids of another dataset?"],
    },
    Case {
        name: "eval: a score that is no number",
        setup: |d| {
            write(
                d,
                "r.csv",
                &format!("{RESULTS_HEADER}0,0,1,x,1 0 0 0 1 0 0 0 1,0 0 500,-1\n"),
            )
        },
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["r.csv: line 2: score 'x' is not a number"],
    },
    Case {
        name: "eval: a rotation of 8 values",
        setup: |d| {
            write(
                d,
                "r.csv",
                &format!("{RESULTS_HEADER}0,0,1,1,1 0 0 0 1 0 0 0,0 0 500,-1\n"),
            )
        },
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["r.csv: line 2: R has 8 values, expected 9"],
    },
    Case {
        name: "eval: a header without obj_id",
        setup: |d| {
            write(
                d,
                "r.csv",
                "scene_id,im_id,score,R,t,time\n0,0,1,1 0 0 0 1 0 0 0 1,0 0 500,-1\n",
            )
        },
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "r.csv: line 1: the header \"scene_id,im_id,score,R,t,time\" has no column \"obj_id\"",
        ],
    },
    Case {
        name: "eval: a split the dataset does not have",
        setup: |d| write(d, "r.csv", RESULTS_HEADER),
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "nope",
            "--results",
            "{d}/r.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["/d: missing split folder `nope` (its splits: test, train)"],
    },
    Case {
        name: "eval: no results file",
        setup: nothing,
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/missing.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["missing.csv: No such file or directory"],
    },
    Case {
        name: "eval: a plot into a folder that does not exist",
        setup: results_from_another_tool,
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/other.csv",
            "--plot",
            "{d}/no/such/p.png",
        ],
        status: 1,
        said: Said::Error,
        says: &["no/such/p.png: No such file or directory (os error 2)"],
    },
    Case {
        name: "eval: another tool's CSV (valid)",
        setup: results_from_another_tool,
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/other.csv",
        ],
        status: 0,
        said: Said::Out,
        says: &[
            "estimates: 1 matched a ground-truth instance, 0 matched none; ground truth: 8 of 9 instances missed",
        ],
    },
];
