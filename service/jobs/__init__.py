"""A job queue in the database: claim with a lease, renew while working, finish or retry."""
