-- Produces: the view src_final (see final.sql) for a file none of whose plot
-- keys is a duplicate (dup_keys is empty): final_reason = the row's reason.
-- Having no join, it keeps the file's row order.
CREATE OR REPLACE TEMP VIEW src_final AS
SELECT *, reason AS final_reason
FROM src_checked;
