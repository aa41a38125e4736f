<?xml version="1.0" encoding="UTF-8"?>
<!--
  Dependency manifest for the embedded Neo4j test server (see README.md).

  This pom builds nothing. It exists only so that
    mvn -q -B -f tools/neo4j/pom.xml dependency:copy-dependencies -DoutputDirectory=DIR
  copies the Neo4j Community runtime jars into DIR (done by neo4j_server.py fetch,
  into a cache outside the repository). Neo4j Community is GPL-3.0: it is downloaded
  on demand and never vendored into this repository.
-->
<project xmlns="http://maven.apache.org/POM/4.0.0"
         xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
         xsi:schemaLocation="http://maven.apache.org/POM/4.0.0 https://maven.apache.org/xsd/maven-4.0.0.xsd">
  <modelVersion>4.0.0</modelVersion>

  <groupId>ipalm</groupId>
  <artifactId>ipalm-neo4j-test-server</artifactId>
  <version>1</version>
  <packaging>pom</packaging>

  <properties>
    <!-- neo4j_server.py reads this property to name the jar cache directory. -->
    <neo4j.version>5.26.30</neo4j.version>
    <project.build.sourceEncoding>UTF-8</project.build.sourceEncoding>
  </properties>

  <dependencies>
    <dependency>
      <groupId>org.neo4j</groupId>
      <artifactId>neo4j</artifactId>
      <version>${neo4j.version}</version>
    </dependency>
    <dependency>
      <groupId>org.neo4j</groupId>
      <artifactId>neo4j-bolt</artifactId>
      <version>${neo4j.version}</version>
    </dependency>
  </dependencies>

  <build>
    <plugins>
      <plugin>
        <groupId>org.apache.maven.plugins</groupId>
        <artifactId>maven-dependency-plugin</artifactId>
        <version>3.8.1</version>
        <configuration>
          <includeScope>runtime</includeScope>
        </configuration>
      </plugin>
    </plugins>
  </build>
</project>
