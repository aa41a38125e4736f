/*
 * Embedded Neo4j Community test server (see README.md).
 *
 * Run without a build step, using the JDK's single-file source launcher:
 *
 *   java -Xmx1g -cp 'LIB/*' Launcher.java HOME_DIR PORT [--ignore-stdin]
 *
 * Starts an embedded DBMS whose home (store files, debug.log) is HOME_DIR, with
 * an unencrypted Bolt connector on 127.0.0.1:PORT and authentication disabled.
 * Once the default database answers a query it prints exactly one line,
 *
 *   READY bolt://127.0.0.1:PORT
 *
 * to stdout and then blocks until it is told to stop:
 *   - SIGTERM or SIGINT (always), or
 *   - EOF on stdin (unless --ignore-stdin is given; use that flag when the
 *     process is started detached with stdin at /dev/null).
 * It then shuts the DBMS down cleanly and exits 0. On a start-up failure it
 * prints a stack trace to stderr and exits 1.
 */

import java.io.InputStream;
import java.nio.file.Path;
import java.time.Duration;
import java.util.concurrent.CountDownLatch;
import java.util.concurrent.atomic.AtomicBoolean;
import org.neo4j.configuration.GraphDatabaseInternalSettings;
import org.neo4j.configuration.GraphDatabaseSettings;
import org.neo4j.configuration.connectors.BoltConnector;
import org.neo4j.configuration.helpers.SocketAddress;
import org.neo4j.dbms.api.DatabaseManagementService;
import org.neo4j.dbms.api.DatabaseManagementServiceBuilder;
import org.neo4j.graphdb.GraphDatabaseService;
import org.neo4j.graphdb.Transaction;
import org.neo4j.logging.NullLogProvider;
import sun.misc.Signal;

public final class Launcher {
    private static final long MIB = 1024L * 1024L;

    private static final CountDownLatch STOP = new CountDownLatch(1);
    private static final AtomicBoolean SHUT_DOWN = new AtomicBoolean(false);
    private static volatile DatabaseManagementService service;

    private Launcher() {}

    public static void main(String[] args) throws Exception {
        if (args.length < 2 || args.length > 3
                || (args.length == 3 && !args[2].equals("--ignore-stdin"))) {
            System.err.println("usage: java -cp 'LIB/*' Launcher.java HOME_DIR PORT [--ignore-stdin]");
            System.exit(2);
        }
        Path home = Path.of(args[0]).toAbsolutePath();
        int port = Integer.parseInt(args[1]);
        boolean watchStdin = args.length < 3;

        // Fallback for anything that exits the JVM without going through main's
        // own shutdown (SIGHUP, System.exit from elsewhere, ...).
        Runtime.getRuntime().addShutdownHook(new Thread(Launcher::shutdown, "neo4j-shutdown"));
        // Turn SIGTERM/SIGINT into an orderly stop, so that the exit code is 0
        // instead of the JVM's default 128+signal.
        for (String name : new String[] {"TERM", "INT"}) {
            try {
                Signal.handle(new Signal(name), sig -> STOP.countDown());
            } catch (IllegalArgumentException e) {
                // Signal not available here; the shutdown hook still applies.
            }
        }

        try {
            service = new DatabaseManagementServiceBuilder(home)
                    .setUserLogProvider(NullLogProvider.getInstance())
                    .setConfig(BoltConnector.enabled, true)
                    .setConfig(BoltConnector.listen_address, new SocketAddress("127.0.0.1", port))
                    .setConfig(BoltConnector.advertised_address, new SocketAddress("127.0.0.1", port))
                    .setConfig(BoltConnector.encryption_level, BoltConnector.EncryptionLevel.DISABLED)
                    .setConfig(GraphDatabaseSettings.auth_enabled, false)
                    .setConfig(GraphDatabaseSettings.pagecache_memory, 128 * MIB)
                    .setConfig(GraphDatabaseSettings.memory_transaction_global_max_size, 256 * MIB)
                    .setConfig(GraphDatabaseSettings.preallocate_logical_logs, false)
                    .setConfig(GraphDatabaseSettings.logical_log_rotation_threshold, 16 * MIB)
                    // By default a cached plan is replanned every 10 s while the statistics
                    // change, which a fast-growing test database always does: each replan of
                    // ipalm's larger queries blocks the request for 0.1-1 s of planning. Their
                    // plans are index-driven and do not improve with fresher statistics.
                    .setConfig(GraphDatabaseSettings.cypher_min_replan_interval, Duration.ofMinutes(10))
                    // Bolt's Netty event loops otherwise idle for a 5 s "quiet period"
                    // each on shutdown, which makes every stop take ~10 s.
                    .setConfig(GraphDatabaseInternalSettings.netty_server_shutdown_quiet_period, 0)
                    .build();

            GraphDatabaseService db = service.database(GraphDatabaseSettings.DEFAULT_DATABASE_NAME);
            try (Transaction tx = db.beginTx()) {
                tx.execute("RETURN 1").close();
                tx.commit();
            }
        } catch (Throwable t) {
            System.err.println("neo4j launcher: start-up failed");
            t.printStackTrace();
            shutdown();
            System.exit(1);
        }

        System.out.println("READY bolt://127.0.0.1:" + port);
        System.out.flush();

        if (watchStdin) {
            Thread watcher = new Thread(Launcher::waitForStdinEof, "stdin-watcher");
            watcher.setDaemon(true);
            watcher.start();
        }
        STOP.await();
        shutdown();
        System.exit(0);
    }

    private static void waitForStdinEof() {
        byte[] buffer = new byte[4096];
        try (InputStream in = System.in) {
            while (in.read(buffer) != -1) {
                // Discard input; only EOF matters.
            }
        } catch (Exception e) {
            // A broken stdin counts as EOF.
        }
        STOP.countDown();
    }

    private static void shutdown() {
        DatabaseManagementService s = service;
        if (s != null && SHUT_DOWN.compareAndSet(false, true)) {
            s.shutdown();
        }
    }
}
