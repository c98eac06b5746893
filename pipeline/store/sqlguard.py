"""What `radalign sql` lets through: one statement of a reading kind, calling no function that changes state.

The database file is opened read-only, but DuckDB can still write elsewhere
from a read-only connection: ``EXPLAIN ANALYZE COPY ... TO`` executes the COPY,
``SET log_query_path`` / ``PRAGMA profiling_output`` / ``enable_logging`` write
query text to any path, ``INSTALL`` fetches code.  So a statement is judged in
three layers, each enough for what it covers:

1. its kind, from DuckDB's own parser: SELECT (which covers WITH ... SELECT,
   VALUES, TABLE, FROM-first, DESCRIBE, SHOW, SUMMARIZE) or EXPLAIN without
   ANALYZE of such a statement; exactly one statement per call;
2. the functions it calls, read from its syntax tree (``json_serialize_sql``):
   table functions from an allow-list of readers and catalogue views (anything
   else, e.g. ``checkpoint()``, ``enable_logging()``, ``query('...')``, is
   refused), and no scalar function with a side effect (``write_log``);
3. the connection (see :func:`pipeline.store.query.open_for_queries`):
   extension auto-install/auto-load off and the configuration locked, so no
   setting can be changed even by a path this module did not foresee.

Reading other files (``read_parquet('archive/*.parquet')`` joined with the
results) stays allowed.
"""
from __future__ import annotations

import json

import duckdb

from pipeline.errors import InputError

ALLOWED_KINDS_TEXT = ("SELECT, WITH ... SELECT, VALUES, TABLE, FROM, DESCRIBE, SHOW, SUMMARIZE "
                      "or EXPLAIN without ANALYZE")

# Table functions that only read: files, generated rows, the catalogue.  A table
# function not listed here is refused (a new DuckDB's functions are refused
# until someone looks at them: tests/store/test_query.py lists the unreviewed).
ALLOWED_TABLE_FUNCTIONS = frozenset("""
range generate_series unnest repeat repeat_row glob summary
read_csv read_csv_auto read_single_csv_file sniff_csv
read_parquet parquet_scan read_single_parquet_file parquet_metadata parquet_schema parquet_file_metadata
parquet_kv_metadata parquet_full_metadata parquet_page_index parquet_bloom_probe
read_json read_json_auto read_json_objects read_json_objects_auto read_ndjson read_ndjson_auto
read_ndjson_objects read_ndjson_objects_auto read_single_json_file json_each json_tree
read_text read_blob read_duckdb
icu_calendar_names pg_timezone_names test_all_types test_vector_types which_secret
histogram histogram_values duckdb_logs_parsed duckdb_profiling_settings
duckdb_approx_database_count duckdb_available_metrics duckdb_columns duckdb_connection_count
duckdb_constraints duckdb_coordinate_systems duckdb_databases duckdb_dependencies duckdb_dialects
duckdb_eviction_queues duckdb_extension_repositories duckdb_extensions duckdb_external_file_cache
duckdb_external_resource_types duckdb_external_resources duckdb_functions duckdb_grammar_extensions
duckdb_indexes duckdb_keywords duckdb_live_query_metrics duckdb_log_contexts duckdb_logs duckdb_memory
duckdb_optimizers duckdb_prepared_statements duckdb_schemas duckdb_secret_type_parameters
duckdb_secret_types duckdb_secrets duckdb_sequences duckdb_settings duckdb_table_sample duckdb_tables
duckdb_temporary_files duckdb_triggers duckdb_types duckdb_variables duckdb_views
pragma_collations pragma_database_size pragma_metadata_info pragma_platform pragma_show
pragma_storage_info pragma_table_info pragma_user_agent pragma_version
""".split())

# Reviewed and refused, with why (kept so that the test can tell a reviewed
# refusal from a function nobody has looked at yet).
REFUSED_TABLE_FUNCTIONS = {
    "checkpoint": "writes the database", "force_checkpoint": "writes the database",
    "enable_logging": "changes settings (log files)", "disable_logging": "changes settings",
    "truncate_duckdb_logs": "changes the logs",
    "enable_profiling": "changes settings (profile files)", "disable_profiling": "changes settings",
    "add_grammar_extension": "changes the parser", "remove_grammar_extension": "changes the parser",
    "register_external_resource": "changes state", "register_external_resource_type": "changes state",
    "create_external_resource": "changes state", "deregister_external_resource": "changes state",
    "destroy_external_resource": "changes state",
    "query": "runs SQL text that is not checked", "query_table": "runs SQL text that is not checked",
    "json_execute_serialized_sql": "runs SQL that is not checked",
    "arrow_scan": "reads process memory by address", "arrow_scan_dumb": "reads process memory by address",
    "python_arrow_scan": "reads process memory", "pandas_scan": "reads process memory",
    "python_map_function": "runs Python code", "seq_scan": "internal",
}

# Scalar functions with a side effect (the others compute values only).
REFUSED_SCALAR_FUNCTIONS = {
    "write_log": "writes to the log", "json_execute_serialized_sql": "runs SQL that is not checked",
    "nextval": "advances a sequence", "setval": "changes a sequence",
    "__internal_json_copy_to_json": "internal to COPY", "__internal_json_copy_to_geojson": "internal to COPY",
}


def _refuse(what: str, why: str = "") -> InputError:
    return InputError(f"`radalign sql` is read-only: {what} is not allowed{why}; it runs one "
                      f"statement of the reading kinds ({ALLOWED_KINDS_TEXT})")


def _article(word: str) -> str:
    return "an" if word[:1] in "AEIOU" else "a"


def _kind_name(statement, text: str) -> str:
    """The statement's kind as a user reads it: its first keyword, with DuckDB's kind where they differ."""
    kind = str(statement.type).rsplit(".", 1)[-1]
    words = text.strip().lstrip("(").split(None, 1)
    first = words[0].upper().rstrip(";") if words else kind
    return first if first == kind or not first.isalpha() else f"{first} ({kind})"


def _tokens(text: str) -> list[tuple[int, str]]:
    """(offset, text) of the statement's tokens, comments left out (DuckDB's tokenizer)."""
    toks = duckdb.tokenize(text)
    ends = [start for start, _ in toks[1:]] + [len(text)]
    return [(start, text[start:end].strip()) for (start, kind), end in zip(toks, ends)
            if "comment" not in str(kind)]


# Words that open a statement: "EXPLAIN (SELECT 1)" explains a query, "EXPLAIN (FORMAT json) ..." has options.
_STATEMENT_WORDS = {"SELECT", "WITH", "VALUES", "FROM", "TABLE", "DESCRIBE", "SHOW", "SUMMARIZE", "("}


def _explained(text: str) -> str:
    """The statement an EXPLAIN explains; refuses EXPLAIN ANALYZE, which executes it."""
    toks = _tokens(text)
    words = [w.upper() for _, w in toks]
    i = 1                                   # the token after EXPLAIN
    if i < len(words) and words[i] in ("ANALYZE", "ANALYSE"):
        raise _refuse("an EXPLAIN ANALYZE statement", " (it executes the statement it explains)")
    if i + 1 < len(words) and words[i] == "(" and words[i + 1] not in _STATEMENT_WORDS:
        depth = 0
        for j in range(i, len(words)):
            if words[j] in ("ANALYZE", "ANALYSE"):
                raise _refuse("an EXPLAIN (ANALYZE) statement", " (it executes the statement it explains)")
            depth += words[j] == "("
            depth -= words[j] == ")"
            if depth == 0:
                i = j + 1
                break
    if i >= len(toks):
        raise InputError("EXPLAIN of what? (no statement follows it)")
    return text[toks[i][0]:]


def _functions(con: duckdb.DuckDBPyConnection, text: str) -> tuple[set[str], set[str]]:
    """(table functions, other functions) a SELECT statement calls, from its syntax tree."""
    tree = json.loads(con.execute("SELECT json_serialize_sql(?)", [text]).fetchall()[0][0])
    if tree.get("error"):
        raise InputError(f"`radalign sql` could not check this statement: {tree.get('error_message', '')}")
    table, other = set(), set()

    def walk(node):
        if isinstance(node, dict):
            if node.get("type") == "TABLE_FUNCTION" and isinstance(node.get("function"), dict):
                table.add(str(node["function"].get("function_name", "")).lower())
            elif "function_name" in node:
                other.add(str(node["function_name"]).lower())
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(tree)
    # A table function's own dict is walked too and lands in `other`: take it out.
    return table, other - table


def check_statement(con: duckdb.DuckDBPyConnection, sql: str) -> str:
    """The one reading statement of ``sql`` (its text), or an InputError naming what is not allowed."""
    try:
        statements = con.extract_statements(sql)
    except (duckdb.Error, ValueError) as exc:
        raise InputError(f"SQL error: {str(exc).splitlines()[0]}") from None
    if not statements:
        raise InputError("no SQL statement given")
    if len(statements) > 1:
        kinds = ", ".join(_kind_name(st, st.query) for st in statements)
        raise _refuse(f"more than one statement ({kinds})", "")
    statement = statements[0]
    text = statement.query
    kind = str(statement.type).rsplit(".", 1)[-1]
    if kind == "EXPLAIN":
        inner = _explained(text)
        check_statement(con, inner)
        return text
    if kind != "SELECT":
        name = _kind_name(statement, text)
        raise _refuse(f"{_article(name)} {name} statement")
    table, other = _functions(con, text)
    for name in sorted(table):
        if name not in ALLOWED_TABLE_FUNCTIONS:
            why = REFUSED_TABLE_FUNCTIONS.get(name, "not on the list of reading functions")
            raise _refuse(f"the table function {name}()", f" ({why})")
    for name in sorted(other):
        if name in REFUSED_SCALAR_FUNCTIONS:
            raise _refuse(f"the function {name}()", f" ({REFUSED_SCALAR_FUNCTIONS[name]})")
    return text
