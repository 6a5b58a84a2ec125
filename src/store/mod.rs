//! The results database (SQLite): schema, migrations, and the queries behind `moldy query`. Not built yet.
