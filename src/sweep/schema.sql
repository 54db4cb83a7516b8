-- The store of an `igoal sweep` run: DIR/sweep.sqlite, in WAL mode. Schema version 1
-- (PRAGMA user_version). Times are unix seconds; a metric that is NaN (a TD error before
-- learning starts, a mean length without a success) is NULL.

-- The sweep file the store was made from (one row).
CREATE TABLE sweep (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    file TEXT NOT NULL,
    text TEXT NOT NULL,
    hash TEXT NOT NULL,
    created REAL NOT NULL,
    igoal_version TEXT NOT NULL
);

-- One row per trial (a resolved run config, trained over its seeds). `overrides` is a JSON
-- object of the dotted keys the grid and random draws set; `folder` is the run folder,
-- relative to DIR; `pid` the process that ran it last.
CREATE TABLE trials (
    id INTEGER PRIMARY KEY,
    config TEXT NOT NULL,
    overrides TEXT NOT NULL,
    status TEXT NOT NULL DEFAULT 'pending'
        CHECK (status IN ('pending', 'running', 'done', 'failed')),
    error TEXT,
    pid INTEGER,
    attempts INTEGER NOT NULL DEFAULT 0,
    started REAL,
    finished REAL,
    seconds REAL,
    folder TEXT NOT NULL,
    median_final_success REAL
);

-- Every evaluation of every seed of every done trial: the columns of seeds.csv. A trial's
-- rows are written in the transaction that marks it done.
CREATE TABLE evals (
    trial INTEGER NOT NULL REFERENCES trials (id),
    seed INTEGER NOT NULL,
    step INTEGER NOT NULL,
    success_rate REAL,
    mean_success_length REAL,
    mean_td_error REAL,
    chosen_td_error REAL,
    candidate_td_error REAL,
    ranked_fraction REAL,
    PRIMARY KEY (trial, seed, step)
) WITHOUT ROWID;
