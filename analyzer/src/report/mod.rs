//! Reports: profiles.json and the terminal dashboard.
